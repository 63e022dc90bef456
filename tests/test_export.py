"""The networks exported to ONNX and run by ONNX Runtime in place of torch."""

import copy
import json

import numpy as np
import pytest
import torch

from structpose import load_pretrained
from structpose.datasets import make_depth_poses
from structpose.networks import HeatmapFCN


def test_the_exported_reference_depth_is_torch_nanmedian():
    """The sort-based lower median that ONNX can express equals torch.nanmedian."""
    net = HeatmapFCN()
    generator = torch.Generator().manual_seed(0)
    for trial in range(60):
        depth = 4 * torch.rand(3, 1, 8 + 2 * (trial % 5), 10, generator=generator)
        depth[torch.rand(depth.shape, generator=generator) < 0.3 * (trial % 4)] = 0
        depth[0] = 0 if trial % 7 == 0 else depth[0]
        mean, valid = net._pooled(depth)
        expected = torch.where(valid, mean, torch.nan).flatten(1).nanmedian(dim=1).values
        torch.testing.assert_close(net._sorted_lower_median(mean, valid), expected,
                                   equal_nan=True, rtol=0, atol=0)
        torch.testing.assert_close(net.reference_depth(depth), expected, equal_nan=True,
                                   rtol=0, atol=0)


def test_a_runtime_without_the_methods_is_refused():
    model = load_pretrained()
    X, _ = make_depth_poses(1, random_state=0)
    with pytest.raises(TypeError, match="runtime must offer heatmaps"):
        model.predict(X, runtime=object())
    with pytest.raises(TypeError, match="runtime must offer"):
        model.proposer_.predict_heatmaps(X, runtime="onnx")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The shipped model's export, written by `structpose export` (one export for the module)."""
    for module in ("onnx", "onnxscript", "onnxruntime"):
        pytest.importorskip(module)
    from structpose.cli import main

    folder = tmp_path_factory.mktemp("onnx") / "export"
    assert main(["export", "--onnx", str(folder)]) == 0
    return load_pretrained(), folder


@pytest.fixture(scope="module")
def hard():
    return make_depth_poses(8, difficulty="hard", random_state=77)


def test_onnx_runtime_predictions_equal_torch(exported, hard):
    from structpose.export import OnnxRuntime

    model, folder = exported
    runtime = OnnxRuntime(folder).check_model(model)
    X, _ = hard
    np.testing.assert_allclose(model.proposer_.predict_heatmaps(X, runtime=runtime),
                               model.proposer_.predict_heatmaps(X), atol=1e-4)
    proposals = model.proposer_.transform(X)
    np.testing.assert_allclose(model.appearance_.match_probabilities(proposals, runtime=runtime),
                               model.appearance_.match_probabilities(proposals), atol=1e-4)
    np.testing.assert_allclose(model.predict(X, runtime=runtime), model.predict(X), atol=1e-4)


def test_the_manifest_and_its_checks(exported, tmp_path):
    from structpose.export import MANIFEST, ONNX_FILES, OnnxRuntime, export_onnx

    model, folder = exported
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["image_shape"] == [212, 256] and manifest["n_parts"] == 19
    assert sorted(manifest["sha256"]) == sorted(ONNX_FILES)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        export_onnx(model, folder)
    # an edited graph
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ONNX_FILES + (MANIFEST,):
        (broken / name).write_bytes((folder / name).read_bytes())
    data = bytearray((broken / "fcn.onnx").read_bytes())
    data[-10] ^= 0xFF
    (broken / "fcn.onnx").write_bytes(bytes(data))
    with pytest.raises(ValueError, match="fcn.onnx: missing or its checksum differs"):
        OnnxRuntime(broken)
    # a newer format
    (broken / "fcn.onnx").write_bytes((folder / "fcn.onnx").read_bytes())
    newer = dict(manifest, format_version=99)
    (broken / MANIFEST).write_text(json.dumps(newer))
    with pytest.raises(ValueError, match="version 99"):
        OnnxRuntime(broken)
    (broken / MANIFEST).write_text("{not json")
    with pytest.raises(ValueError, match="not a structpose ONNX manifest"):
        OnnxRuntime(broken)
    # another model's networks
    other = copy.deepcopy(model)
    with torch.no_grad():
        next(other.proposer_.network_.parameters()).add_(1e-3)
    with pytest.raises(ValueError, match="networks of another model"):
        OnnxRuntime(folder).check_model(other)


def test_cli_export_and_predict_with_onnx(exported, hard, tmp_path, capsys):
    from structpose.cli import main

    model, out = exported
    X, _ = hard
    assert main(["export", "--onnx", str(out)]) != 0
    assert "--force" in capsys.readouterr().err
    np.save(tmp_path / "frames.npy", X[:3])
    poses = tmp_path / "poses.jsonl"
    assert main(["predict", "--stream", str(tmp_path / "frames.npy"), "--onnx", str(out),
                 "--out", str(poses)]) == 0
    joints = np.array([[[j["u"], j["v"], j["depth"]] for j in json.loads(line)["joints"].values()]
                       for line in poses.read_text().splitlines()])
    np.testing.assert_allclose(joints, model.predict(X[:3]), atol=1e-4)
    assert main(["predict", "--stream", str(tmp_path / "frames.npy"), "--onnx", str(out),
                 "--max-people", "2"]) != 0
    assert "does not apply with --max-people" in capsys.readouterr().err


def test_export_leaves_the_model_s_networks_as_they_were(exported, tmp_path):
    from structpose.export import export_onnx

    model = copy.deepcopy(exported[0])
    model.appearance_.network_.train()
    before = {k: v.clone() for k, v in model.proposer_.network_.state_dict().items()}
    export_onnx(model, tmp_path / "again")
    assert model.appearance_.network_.training          # its mode, not the export's eval
    after = model.proposer_.network_.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)   # batch norm not folded in
