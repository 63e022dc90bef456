"""The networks of a fitted StructPose as ONNX files, and ONNX Runtime in their place.

:func:`export_onnx` writes the two networks of a fitted
:class:`~structpose.pipeline.StructPose` (batch norm folded into the
convolutions) as three ONNX graphs and a manifest; :class:`OnnxRuntime` runs
them with ONNX Runtime as a drop-in for the torch networks
(``model.predict(X, runtime=OnnxRuntime(folder))``), while the candidates,
the structured stage and the decoding stay NumPy. Needs the ``onnx`` extra
(``pip install "structpose[onnx]"``: onnx, onnxscript, onnxruntime).

The folder holds:

- ``fcn.onnx``: depth ``(batch, 1, height, width)`` float32 metres ->
  heat maps ``(batch, n_parts, h, w)``;
- ``matchnet_tower.onnx``: patches ``(m, 1, S, S)`` (any ``S`` >= the patch
  size) -> embeddings ``(m, n_features, (S - patch_size) / 2 + 1, ...)``;
- ``matchnet_head.onnx``: candidate embeddings ``(n, n_parts, m,
  n_features)`` and template embeddings ``(n_parts, T, n_features)`` ->
  match probabilities ``(n, n_parts, m, T)``;
- ``structpose-onnx.json``: the format, the structpose version, the image
  shape, and each graph's SHA-256, checked on loading.
"""

import copy
import hashlib
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import __version__
from ._torch import fold_batch_norm
from .utils.io import atomic_write

__all__ = ["export_onnx", "OnnxRuntime", "network_fingerprint", "ONNX_FILES", "MANIFEST"]

ONNX_FILES = ("fcn.onnx", "matchnet_tower.onnx", "matchnet_head.onnx")
"""The graphs :func:`export_onnx` writes."""

MANIFEST = "structpose-onnx.json"
"""The manifest :func:`export_onnx` writes beside them."""

_FORMAT = "structpose-onnx"
_FORMAT_VERSION = 1
_OPSET = 18


class _MatchHead(nn.Module):
    """The metric head of every (candidate, template) pair of a part, as one graph."""

    def __init__(self, network):
        super().__init__()
        self.candidate_hidden = network.candidate_hidden
        self.template_hidden = network.template_hidden
        self.weight = nn.Parameter(network.output.weight[1] - network.output.weight[0])
        self.bias = nn.Parameter(network.output.bias[1] - network.output.bias[0])

    def forward(self, candidates, templates):
        hidden = (self.candidate_hidden(candidates)[..., :, None, :]
                  + self.template_hidden(templates)[None, :, None, :, :])
        return torch.sigmoid(torch.relu(hidden) @ self.weight + self.bias)


def _import_onnx():
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"ONNX export needs the onnx extra: pip install \"structpose[onnx]\" "
                          f"({exc.name} is missing)") from None


def _sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def network_fingerprint(model):
    """SHA-256 of a fitted StructPose's network weights and templates (a hex string).

    The manifest records it, so that :meth:`OnnxRuntime.check_model` can tell
    whether an export belongs to a model.
    """
    digest = hashlib.sha256()
    for network in (model.proposer_.network_, model.appearance_.network_):
        for name, tensor in network.state_dict().items():
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(tensor.detach().cpu().numpy()).tobytes())
    digest.update(np.ascontiguousarray(model.appearance_.templates_).tobytes())
    return digest.hexdigest()


def _export(module, args, path, input_names, output_names, dynamic_shapes):
    """``torch.onnx.export`` of ``module`` to ``path``, written atomically.

    The exporter's notes on optional packages (torchvision) and its own
    deprecations say nothing about this graph: they are silenced.
    """
    def write(tmp):
        exporter_log = logging.getLogger("torch.onnx")
        level = exporter_log.level
        exporter_log.setLevel(logging.ERROR)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)
                warnings.filterwarnings("ignore", message=".*axis name.*", category=UserWarning)
                program = torch.onnx.export(module.eval(), args, input_names=input_names,
                                            output_names=output_names,
                                            dynamic_shapes=dynamic_shapes, opset_version=_OPSET,
                                            dynamo=True, verbose=False)
        finally:
            exporter_log.setLevel(level)
        program.save(tmp)
    atomic_write(path, write)


def export_onnx(model, folder, *, overwrite=False):
    """Write the networks of a fitted StructPose as ONNX files.

    Parameters
    ----------
    model : StructPose
        Fitted.
    folder : str or Path
        Created if missing; its ONNX files and manifest are written
        atomically.
    overwrite : bool, default=False
        Replace files of a previous export there.

    Returns
    -------
    folder : Path

    Raises
    ------
    FileExistsError
        If the folder holds an export and ``overwrite`` is False.
    ImportError
        Without the ``onnx`` extra.
    """
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(model, "round_structures_")
    _import_onnx()
    folder = Path(folder)
    existing = [name for name in ONNX_FILES + (MANIFEST,) if (folder / name).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{folder / existing[0]} exists; pass overwrite=True (--force) "
                              "to replace it")
    folder.mkdir(parents=True, exist_ok=True)
    height, width = model.image_shape_
    # copies on the CPU: the model's own networks keep their device and mode
    fcn = fold_batch_norm(model.proposer_.network_).to("cpu").eval()
    matchnet = copy.deepcopy(model.appearance_.network_).to("cpu").eval()
    templates = model.appearance_.templates_
    batch, m = torch.export.Dim("batch"), torch.export.Dim("m")
    side = torch.export.Dim("side", min=matchnet.patch_size)
    with torch.no_grad():
        _export(fcn, (torch.full((2, 1, height, width), 2.0),), folder / "fcn.onnx",
                ["depth"], ["heatmaps"], ({0: batch},))
        tower = matchnet.inference_tower()
        region = matchnet.patch_size + 20
        _export(tower, (torch.zeros(3, 1, region, region),), folder / "matchnet_tower.onnx",
                ["patches"], ["embeddings"], ({0: m, 2: side, 3: side},))
        k, n_templates = templates.shape[:2]
        features = matchnet.n_features
        _export(_MatchHead(matchnet), (torch.zeros(2, k, 5, features),
                                       torch.zeros(k, n_templates, features)),
                folder / "matchnet_head.onnx", ["candidates", "templates"], ["probabilities"],
                ({0: batch, 2: m}, None))
    manifest = {"format": _FORMAT, "format_version": _FORMAT_VERSION,
                "structpose_version": __version__, "image_shape": [height, width],
                "n_parts": int(k), "n_templates": int(n_templates),
                "model_fingerprint": network_fingerprint(model),
                "sha256": {name: _sha256(folder / name) for name in ONNX_FILES}}
    atomic_write(folder / MANIFEST,
                 lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2) + "\n"))
    return folder


class OnnxRuntime:
    """The graphs of an :func:`export_onnx` folder, run by ONNX Runtime in place of torch.

    Pass it as ``runtime`` to ``StructPose.predict`` (and the stages'
    ``transform``); it offers ``heatmaps``, ``embed`` and ``match`` on CPU
    torch tensors (``structpose.utils.validation.RUNTIME_METHODS``).

    Parameters
    ----------
    folder : str or Path
        Written by :func:`export_onnx`.
    providers : list of str, default=None
        ONNX Runtime execution providers; None: ``["CPUExecutionProvider"]``.
    n_threads : int, default=None
        Threads per graph (``intra_op_num_threads``); None: ONNX Runtime's
        choice (the physical cores).

    Raises
    ------
    ValueError
        If the manifest is missing, of another format or version, or a graph's
        checksum differs from it (a one-line message naming the file).
    """

    def __init__(self, folder, *, providers=None, n_threads=None):
        _import_onnx()
        import onnxruntime

        folder = Path(folder)
        manifest_path = folder / MANIFEST
        try:
            manifest = json.loads(manifest_path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{manifest_path}: not a structpose ONNX manifest "
                             f"({type(exc).__name__}: {exc})") from None
        if manifest.get("format") != _FORMAT or manifest.get("format_version") != _FORMAT_VERSION:
            raise ValueError(f"{manifest_path}: format {manifest.get('format')!r} version "
                             f"{manifest.get('format_version')!r}; this structpose reads "
                             f"{_FORMAT!r} version {_FORMAT_VERSION}")
        for name in ONNX_FILES:
            path = folder / name
            if not path.is_file() or _sha256(path) != manifest["sha256"].get(name):
                raise ValueError(f"{path}: missing or its checksum differs from {MANIFEST}; "
                                 "export the model again")
        options = onnxruntime.SessionOptions()
        if n_threads is not None:
            options.intra_op_num_threads = int(n_threads)
        providers = ["CPUExecutionProvider"] if providers is None else list(providers)
        self.folder, self.manifest = folder, manifest
        self.graphs = {name: onnxruntime.InferenceSession(str(folder / name), options,
                                                          providers=providers)
                       for name in ONNX_FILES}

    def check_model(self, model):
        """Raise a ValueError unless the export was made from ``model``'s networks."""
        if self.manifest.get("model_fingerprint") != network_fingerprint(model):
            raise ValueError(f"{self.folder} holds the networks of another model; export this "
                             "one with `structpose export MODEL --onnx DIR`")
        if list(self.manifest["image_shape"]) != list(model.image_shape_):
            raise ValueError(f"{self.folder} was exported for {self.manifest['image_shape']} "
                             f"images, the model takes {list(model.image_shape_)}")
        return self

    def _run(self, name, **inputs):
        arrays = {key: np.ascontiguousarray(value.detach().cpu().numpy(), dtype=np.float32)
                  for key, value in inputs.items()}
        return torch.from_numpy(self.graphs[name].run(None, arrays)[0])

    def heatmaps(self, depth):
        """The FCN: depth (batch, 1, height, width) metres -> heat maps (batch, n_parts, h, w)."""
        return self._run("fcn.onnx", depth=depth)

    def embed(self, patches):
        """The tower: patches (m, 1, S, S) -> embeddings (m, n_features, h, w)."""
        return self._run("matchnet_tower.onnx", patches=patches)

    def match(self, candidates, templates):
        """The head: (n, n_parts, m, n_features), (n_parts, T, n_features) -> (n, n_parts, m, T).

        One image per run, so that the pairs' hidden activations stay small.
        """
        return torch.cat([self._run("matchnet_head.onnx", candidates=candidates[i:i + 1],
                                    templates=templates) for i in range(len(candidates))])
