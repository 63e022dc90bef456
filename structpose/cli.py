"""Command-line interface: ``structpose {demo,train,evaluate,predict,preview,render}``.

The CLI only wires estimators and datasets together; every algorithm lives in
the library. Errors a user can fix (missing files, wrong formats, bad options)
are reported as one line on stderr with exit status 2, not as a traceback.
Every command that writes checks and claims its outputs
(:func:`~structpose.utils.io.claim_outputs`) before it reads any data, and an
interruption (SIGINT, SIGTERM) ends it with one line saying what was written.
"""

import argparse
import signal
import sys
import threading

import numpy as np

from . import __version__

__all__ = ["main"]


class CLIError(Exception):
    """An error caused by the command line or the files it names."""


def _add_preview(subparsers):
    p = subparsers.add_parser(
        "preview", help="render synthetic depth samples with their skeletons to a PNG",
        description="Render a grid of synthetic depth images with the true skeletons drawn.")
    p.add_argument("--n-samples", type=int, default=12, help="number of images (default 12)")
    _add_rendering_arguments(p)
    p.add_argument("--out", default="samples.png",
                   help="output figure (default samples.png; no suffix: PNG)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.set_defaults(run=_run_preview)


def _add_rendering_arguments(p):
    """``--difficulty``, ``--bodies`` and ``--seed`` of the commands that render images."""
    p.add_argument("--difficulty", default="normal",
                   help="easy | normal | hard, or a number in [0, 1] (default normal)")
    p.add_argument("--bodies", default="training",
                   help="training | held_out: subjects outside every training range, to "
                        "check generalisation (default training)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _run_preview(args):
    from .datasets import make_depth_poses
    from .datasets.sources import parse_difficulty
    from .plotting import figure_path, plot_samples
    from .utils.io import Output, atomic_write

    out = figure_path(args.out, "--out")
    with _claim(args, [Output("--out", out)]):
        X, y = make_depth_poses(args.n_samples, difficulty=parse_difficulty(args.difficulty),
                                bodies=args.bodies, random_state=args.seed)
        fig = plot_samples(X, y)
        atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=100, bbox_inches="tight"))
    print(f"wrote {out} ({len(X)} samples, difficulty {args.difficulty})")


def _add_render(subparsers):
    p = subparsers.add_parser(
        "render", help="render a synthetic training set to disk (for --data npy:FOLDER)",
        description="Render synthetic depth images with their joints into a dataset folder "
                    "(depth.npy: uint16 millimetres, joints.npy), chunk by chunk, so any "
                    "size fits in memory; train on it with --data npy:FOLDER.")
    p.add_argument("--n-samples", type=int, required=True, help="number of images")
    _add_rendering_arguments(p)
    p.add_argument("--out", required=True, help="dataset folder")
    p.add_argument("--force", action="store_true", help="replace an existing dataset there")
    p.add_argument("--n-jobs", type=int, default=None, help="rendering processes")
    p.set_defaults(run=_run_render)


def _run_render(args):
    from .datasets import render_dataset
    from .datasets.sources import parse_difficulty
    from .utils.io import Output

    with _claim(args, [Output("--out", args.out, folder=True,
                              contents=("depth.npy", "joints.npy"))]):
        data = render_dataset(args.out, args.n_samples,
                              difficulty=parse_difficulty(args.difficulty), bodies=args.bodies,
                              random_state=args.seed, n_jobs=args.n_jobs,
                              overwrite=args.force, verbose=1)
    print(f"wrote {len(data)} images of {data.image_shape[0]}x{data.image_shape[1]} to "
          f"{args.out} (train on it with --data npy:{args.out})")


def _add_demo(subparsers):
    p = subparsers.add_parser(
        "demo", help="the paper's tables for the shipped model and a model trained here",
        description="Render a held-out hard synthetic test set (cached), print the paper's "
                    "tables for the model shipped with structpose and its ablations, train "
                    "StructPose on fewer images in the time left (about 6 minutes in all on "
                    "2 cores) and add its row; figures, a JSON file and the trained model go "
                    "to the report folder. --full trains every model at the paper's scale.")
    p.add_argument("--full", action="store_true",
                   help="train every model of Table 1 at the paper's scale (the run that "
                        "produced the shipped model) instead of evaluating the shipped one")
    p.add_argument("--quick", action="store_true",
                   help="the --full code path on small data and few epochs (about a minute)")
    p.add_argument("--out", default="structpose_report", help="report folder")
    p.add_argument("--force", action="store_true",
                   help="write the report into an --out folder that is not empty")
    p.add_argument("--cache", default=None,
                   help="dataset cache folder (default $STRUCTPOSE_CACHE or ~/.cache/structpose)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--n-jobs", type=int, default=None,
                   help="parallel jobs for the oracle passes and the rendering (default: the "
                        "oracles on one, the rendering on every core)")
    p.set_defaults(run=_run_demo)


def _run_demo(args):
    from .demo import default_cache_dir, run_demo
    from .utils.io import Output

    cache = args.cache if args.cache is not None else default_cache_dir()
    with _claim(args, [Output("--out", args.out, folder=True),
                       Output("--cache", cache, folder=True, shared=True)],
                {"shipped-model": _shipped_models()}):
        run_demo(args.out, full=args.full, quick=args.quick, cache_dir=cache,
                 random_state=args.seed, n_jobs=args.n_jobs)


def _depth_scale(value):
    """The ``--depth-scale`` type: metres per stored unit, a finite number > 0."""
    import math

    try:
        scale = float(value)
    except ValueError:
        scale = math.nan
    if not (math.isfinite(scale) and scale > 0):
        raise argparse.ArgumentTypeError(
            f"expected metres per stored depth unit, a finite number > 0 (0.001 for "
            f"millimetres), got {value!r}")
    return scale


def _cli_words(exc):
    """A library ValueError about data, in the command line's words (``--depth-scale``)."""
    return CLIError(str(exc).replace("pass depth_scale=", "pass --depth-scale ")
                    .replace("depth_scale applies", "--depth-scale applies")
                    .replace("with depth_scale", "with --depth-scale")
                    .replace("where the loader/CLI offers it", "(metres per stored unit)")
                    .replace("data '", "--data '", 1))


def load_data(spec, *, split="train", seed=0, depth_scale=None):
    """:func:`~structpose.datasets.sources.open_dataset`, its errors in the CLI's words."""
    from .datasets.sources import open_dataset

    try:
        return open_dataset(spec, split=split, seed=seed, depth_scale=depth_scale)
    except ValueError as exc:
        raise _cli_words(exc) from None


def _add_data_arguments(p):
    from .datasets.sources import DATA_SPECS

    p.add_argument("--data", default="synthetic", help=DATA_SPECS)
    p.add_argument("--split", default="train", choices=["train", "test"],
                   help="K2HPD split (default train)")
    p.add_argument("--depth-scale", type=_depth_scale, default=None, metavar="METRES",
                   help="metres per stored depth unit of --data (default: the format's; "
                        "ITOP 1 = metres; K2HPD's 8-bit levels need one)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _stage_default(stage, name):
    """The default of a stage's parameter, read from its class (``--help`` shows the truth)."""
    import inspect

    if stage == "proposer":
        from .fcn import PartProposer as cls
    else:
        from .pictorial_svm import PictorialStructureSVM as cls
    return inspect.signature(cls).parameters[name].default


def _add_train(subparsers):
    from .pictorial_svm import LEARNERS

    p = subparsers.add_parser(
        "train", help="train StructPose and save it (structpose's safe model format)",
        description="Train the whole method (FCN, appearance network, structured SVM) with "
                    "StructPose's defaults, overriding only what is given here, and save the "
                    "fitted estimator. Every parameter is checked before the data are loaded; "
                    "the trained networks are cached as soon as they exist, so a failure in a "
                    "later stage loses no training: rerun the same command. Under "
                    "`torchrun --nproc-per-node N -m structpose train ...` the networks train "
                    "as N replicas, nothing is cached and only rank 0 writes --out.")
    _add_data_arguments(p)
    p.add_argument("--out", required=True,
                   help="output model file, e.g. model.structpose (the safe format: arrays and "
                        "JSON, no pickle; read it with structpose.load or --model)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--epochs", type=int, default=None,
                   help="FCN epochs, proposer__n_epochs (default "
                        f"{_stage_default('proposer', 'n_epochs')})")
    p.add_argument("--C", type=float, default=None,
                   help=f"structured SVM regularisation, structure__estimator__C (default "
                        f"{_stage_default('structure', 'C')})")
    p.add_argument("--learner", default=None, choices=sorted(LEARNERS),
                   help="structured SVM solver, structure__estimator__learner (default "
                        f"{_stage_default('structure', 'learner')})")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="any StructPose parameter by its nested name, e.g. "
                        "--set structure__estimator__C=0.03 --set appearance__n_epochs=8 "
                        "(VALUE is a Python literal; repeatable)")
    p.add_argument("--cache", default=None,
                   help="folder caching the trained networks (default OUT.cache, removed "
                        "after a successful run; a given folder is kept)")
    p.add_argument("--n-jobs", type=int, default=None)
    p.set_defaults(run=_run_train)


def _parse_assignments(items):
    """``["a__b=1", ...]`` -> ``{"a__b": 1, ...}`` with literal values (strings otherwise)."""
    import ast

    params = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise CLIError(f"--set {item!r}: expected NAME=VALUE, e.g. structure__C=0.1")
        try:
            params[name.strip()] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            params[name.strip()] = text
    return params


def train_estimator(args, skeleton, camera):
    """The ``StructPose`` that ``structpose train`` fits: the defaults, overridden by ``args``."""
    from .pipeline import StructPose

    params = {"proposer__skeleton": skeleton, "structure__estimator__skeleton": skeleton,
              "structure__estimator__camera": camera}
    for option, name in (("epochs", "proposer__n_epochs"), ("C", "structure__estimator__C"),
                         ("learner", "structure__estimator__learner")):
        if getattr(args, option) is not None:
            params[name] = getattr(args, option)
    params.update(_parse_assignments(args.set))
    model = StructPose(n_jobs=args.n_jobs, random_state=args.seed, verbose=1)
    for name, value in params.items():
        try:
            model.set_params(**{name: value})
        except ValueError:
            stage = name.partition("__")[0]
            raise CLIError(f"{name}: not a parameter of StructPose's {stage!r} stage (names "
                           "are stage__parameter, e.g. structure__C)") from None
    return model


def _run_train(args):
    import shutil
    from contextlib import nullcontext
    from pathlib import Path

    from .datasets.sources import data_conventions, data_paths
    from .model_io import save
    from .utils.io import Output, check_outputs
    from .utils.launch import torchrun_rank

    # Under torchrun every process trains the networks' replicas, rank 0 alone
    # writes, and nothing is cached (a replica loading a cache would stall the rest).
    rank, world_size = torchrun_rank()
    replicated, writer = world_size > 1, rank == 0
    if Path(args.out).suffix.lower() in _PICKLE_SUFFIXES:
        raise CLIError(f"--out {args.out}: models are written in structpose's safe format, "
                       "not as pickles; name the file e.g. model.structpose")
    if replicated and args.cache is not None:
        raise CLIError("--cache cannot be used under torchrun: the replicas must all train "
                       "the same stages")
    cache = Path(args.cache if args.cache is not None else str(args.out) + ".cache")
    outputs = [Output("--out", args.out),
               Output("--cache", None if replicated else cache, folder=True, shared=True)]
    inputs = {"--data": data_paths(args.data)}
    check_outputs(outputs, inputs, force=args.force)
    skeleton, camera = data_conventions(args.data)
    model = train_estimator(args, skeleton, camera)
    model.check_params()       # before the data are loaded or rendered
    model.set_params(memory=None if replicated else cache)
    with _claim(args, outputs, inputs) if writer else nullcontext():
        data, _, _ = load_data(args.data, split=args.split, seed=args.seed,
                               depth_scale=args.depth_scale)
        try:
            model.fit(data)
        except KeyboardInterrupt as exc:
            if not replicated and _cached_results(cache):
                exc.note = f"networks cached in {cache}; rerun to resume"
            raise
        except BaseException:
            if not replicated and _cached_results(cache):
                print(f"structpose train: the stages trained so far are cached in {cache}; "
                      "rerun the same command to continue from them", file=sys.stderr)
            raise
        model.set_params(memory=None)
        if not writer:
            return
        save(model, args.out, overwrite=args.force)
        if args.cache is None and not replicated:
            shutil.rmtree(cache, ignore_errors=True)
    members = getattr(model.structure_, "estimators_", [model.structure_])
    gaps = ", ".join(f"{100 * r['relative_gap']:.2f} %" for r in members[0].learner_.rounds_)
    print(f"trained on {len(data)} images (structured SVM: {len(members)} member(s) on "
          f"{len(model.structure_subset_)} of them; first member's duality gap per CCCP round: "
          f"{gaps}); model written to {args.out}")


def _cached_results(cache):
    """How many fitted stages a ``StructPose(memory=cache)`` folder holds.

    joblib stores each cached call's result as an ``output.pkl``.
    """
    from pathlib import Path

    return sum(1 for _ in Path(cache).rglob("output.pkl")) if Path(cache).is_dir() else 0


_PICKLE_SUFFIXES = (".joblib", ".pkl", ".pickle")


def load_model(path):
    """The StructPose a ``--model`` names, with one-line errors.

    None: the model shipped with the package
    (:func:`~structpose.pretrained.load_pretrained`). A ``.structpose`` file (or
    any other name) is read with :func:`structpose.load`, which runs no code from
    the file; a ``.joblib`` / ``.pkl`` file is a pickle, which can run arbitrary
    code when loaded: it is loaded with a warning, and only files you trust
    should be.
    """
    from pathlib import Path

    from .pipeline import StructPose

    if path is None:
        from .pretrained import load_pretrained

        try:
            return load_pretrained()
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"the shipped model cannot be read: {exc}") from None
    if Path(path).is_dir():
        raise CLIError(f"--model {path}: is a folder, expected a model file")
    if not Path(path).exists():
        raise CLIError(f"--model {path}: model file not found")
    if Path(path).suffix.lower() in _PICKLE_SUFFIXES:
        model = _load_pickle(path)
    else:
        from .model_io import load

        try:
            model = load(path)
        except ValueError as exc:
            raise CLIError(f"--model {_one_line(exc)}") from None
    if not isinstance(model, StructPose):
        raise CLIError(f"--model {path}: holds a {type(model).__name__}, not a StructPose model")
    return model


def _model_name(path):
    return "the shipped model" if path is None else f"--model {path}"


def _model_file(path):
    """The file ``--model`` reads: ``path``, or the shipped model's (None if it is missing)."""
    if path is not None:
        return path
    from .pretrained import pretrained_path

    try:
        return str(pretrained_path())
    except FileNotFoundError:
        return None


def _shipped_models():
    """The folder of the models shipped with the package (the demo reads them), or None."""
    from pathlib import Path

    model = _model_file(None)
    return None if model is None else str(Path(model).parent)


def _load_pickle(path):
    import pickle

    import joblib

    print(f"structpose: warning: {path} is a pickle, and loading a pickle can run any code "
          "it holds; load only files you trust (structpose train writes the safe "
          ".structpose format)", file=sys.stderr)
    try:
        return joblib.load(path)
    except FileNotFoundError:
        raise CLIError(f"--model {path}: model file not found") from None
    except (pickle.UnpicklingError, EOFError, ValueError, KeyError, AttributeError,
            ImportError, IndexError, TypeError, OSError) as exc:
        raise CLIError(f"--model {path}: cannot read model file: not a structpose model or "
                       f"corrupt ({type(exc).__name__}: {exc})") from None


def _add_evaluate(subparsers):
    p = subparsers.add_parser(
        "evaluate", help="PDJ of a saved model on a dataset",
        description="Print PDJ at 0.05/0.10/0.15/0.20, their average and per-joint PDJ@0.10.")
    p.add_argument("--model", default=None,
                   help="model file written by `structpose train` (.structpose); default: the "
                        "model shipped with structpose. A .joblib pickle also loads, with a "
                        "warning: loading a pickle runs code, so load only files you trust")
    _add_data_arguments(p)
    p.set_defaults(run=_run_evaluate)


def _run_evaluate(args):
    from .datasets.base import predict_labelled
    from .metrics import PAPER_THRESHOLDS, pdj_curve, pdj_score

    model = load_model(args.model)
    data, skeleton, _ = load_data(args.data, split=args.split, seed=args.seed,
                                  depth_scale=args.depth_scale)
    if len(data) == 0:
        raise CLIError(f"--data {args.data}: holds no images; nothing to evaluate")
    trained_on = model.proposer_.skeleton
    if trained_on != skeleton:
        raise CLIError(
            f"the skeletons differ: {_model_name(args.model)} predicts the "
            f"{trained_on.n_joints} joints of {trained_on.name or 'its skeleton'}, --data "
            f"{args.data} is labelled with the {skeleton.n_joints} joints of "
            f"{skeleton.name or 'another'}; evaluate a model on data of the skeleton it was "
            "trained on")
    pred, y = predict_labelled(model.predict, data, verbose=1, desc="evaluate")
    _, pdj = pdj_curve(y, pred, PAPER_THRESHOLDS, skeleton=skeleton)
    print("  ".join(f"PDJ@{t:.2f}={100 * v:.1f}%" for t, v in zip(PAPER_THRESHOLDS, pdj))
          + f"  average={100 * pdj.mean():.1f}%  ({len(data)} images)")
    for name, v in zip(skeleton.names, pdj_score(y, pred, threshold=0.1, skeleton=skeleton,
                                                  per_joint=True)):
        print(f"  {name:>14}: {100 * v:5.1f}%")


def read_depth_file(path, depth_scale=None):
    """:func:`~structpose.datasets.sources.read_depth_image`, its errors in the CLI's words."""
    from .datasets.sources import read_depth_image

    try:
        return read_depth_image(path, depth_scale)
    except ValueError as exc:
        raise _cli_words(exc) from None


def _add_predict(subparsers):
    p = subparsers.add_parser(
        "predict", help="joints of a depth image, or of a stream of frames, as JSON",
        description="Predict the joints of a depth image (.npy in metres or 16-bit PNG in "
                    "millimetres) and write them as JSON; optionally draw an overlay PNG. "
                    "With --stream, predict a sequence of frames in batches and write one "
                    "JSON line per frame.")
    p.add_argument("--model", default=None,
                   help="model file written by `structpose train` (.structpose); default: the "
                        "model shipped with structpose. A .joblib pickle also loads, with a "
                        "warning: loading a pickle runs code, so load only files you trust")
    p.add_argument("image", nargs="?", default=None,
                   help="depth image: .npy (metres) or 16-bit .png (millimetres)")
    p.add_argument("--stream", default=None, metavar="FOLDER_OR_NPY",
                   help="frames in order instead of one image: a folder of .png / .npy images "
                        "(sorted by name) or one .npy of shape (T, H, W) in metres")
    p.add_argument("--batch-size", type=int, default=32,
                   help="frames predicted together with --stream (default 32)")
    p.add_argument("--max-people", type=int, default=None, metavar="N",
                   help="find up to N people per image (structpose.MultiPersonPose with its "
                        "defaults) and write a list of people with a score each; default: "
                        "one skeleton per image")
    p.add_argument("--onnx", default=None, metavar="DIR",
                   help="run the networks with ONNX Runtime from the files `structpose export` "
                        "wrote for this model (the onnx extra); default: torch")
    p.add_argument("--smooth", action="store_true",
                   help="with --stream: smooth the joints across frames (structpose.temporal."
                        "OneEuroFilter with its defaults, at --fps); off by default")
    p.add_argument("--fps", type=float, default=30.0,
                   help="frames per second of the stream, for --smooth (default 30)")
    p.add_argument("--out", default=None,
                   help="JSON output path (JSON lines with --stream; default: print)")
    p.add_argument("--overlay", default=None, help="also write a PNG with the skeleton drawn")
    p.add_argument("--depth-scale", type=_depth_scale, default=None, metavar="METRES",
                   help="metres per stored unit of the image (default: .npy 1 = metres, "
                        "16-bit PNG 0.001 = millimetres)")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing --out or --overlay file")
    p.set_defaults(run=_run_predict)


def _run_predict(args):
    from .plotting import figure_path
    from .utils.io import Output

    if (args.image is None) == (args.stream is None):
        raise CLIError("give one depth image or --stream FOLDER_OR_NPY")
    if args.stream is not None and args.overlay is not None:
        raise CLIError("--overlay draws one image; it does not apply with --stream")
    if args.batch_size < 1:
        raise CLIError(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.max_people is not None and args.max_people < 1:
        raise CLIError(f"--max-people must be at least 1, got {args.max_people}")
    if args.smooth and args.stream is None:
        raise CLIError("--smooth smooths a stream's frames; give --stream FOLDER_OR_NPY")
    if args.smooth and args.max_people is not None:
        raise CLIError("--smooth follows one person from frame to frame; it does not apply "
                       "with --max-people")
    if not args.fps > 0:
        raise CLIError(f"--fps must be positive, got {args.fps}")
    if args.onnx is not None and args.max_people is not None:
        raise CLIError("--onnx runs one skeleton per image; it does not apply with --max-people")
    # Before any work: a wrong output path must not cost a model load.
    overlay = None if args.overlay is None else figure_path(args.overlay, "--overlay")
    source = {"image": args.image} if args.stream is None else {"--stream": args.stream}
    with _claim(args, [Output("--out", args.out), Output("--overlay", overlay)],
                {"--model": _model_file(args.model), "--onnx": args.onnx, **source}):
        if args.stream is None:
            _predict(args, overlay)
        else:
            _predict_stream(args)


_UNITS = {"u": "pixels", "v": "pixels", "depth": "metres"}


def _joint_record(joints, skeleton):
    return {n: dict(zip("uv", map(float, j[:2])), depth=float(j[2]))
            for n, j in zip(skeleton.names, joints)}


def _pose_record(name, joints, skeleton):
    return {"image": name, "units": _UNITS, "joints": _joint_record(joints, skeleton)}


def _people_record(name, joints, scores, skeleton):
    """Every person found, best first; ``joints`` (max_people, n_joints, 3), absent rows NaN."""
    found = ~np.isnan(scores)
    return {"image": name, "units": _UNITS,
            "people": [{"score": float(score), "joints": _joint_record(person, skeleton)}
                       for person, score in zip(joints[found], scores[found])]}


def _model_camera(model):
    """The camera a fitted StructPose's structured stage uses."""
    structure = model.structure_
    member = structure.estimators_[0] if hasattr(structure, "estimators_") else structure
    return member.resolve_camera(model.image_shape_)


class _Predictor:
    """The model's predictions as JSON records: one skeleton, up to ``max_people``, or one
    skeleton smoothed across the batches of a stream (``smooth_fps``)."""

    def __init__(self, model, max_people, smooth_fps=None, onnx=None):
        self.skeleton = model.proposer_.skeleton
        self.people = self.filter = self.runtime = None
        self.model = model
        if onnx is not None:
            from .export import OnnxRuntime

            self.runtime = OnnxRuntime(onnx).check_model(model)
        if smooth_fps is not None:
            from .temporal import OneEuroFilter

            self.filter = OneEuroFilter(_model_camera(model), fps=smooth_fps)
        if max_people is not None:
            from sklearn.frozen import FrozenEstimator

            from .multi_person import MultiPersonPose

            self.people = MultiPersonPose(FrozenEstimator(model), max_people=max_people,
                                          camera=_model_camera(model),
                                          skeleton=self.skeleton).fit(None)

    def records(self, names, depths):
        """JSON-ready records of a batch, and each image's skeletons (n_people, n_joints, 3)."""
        if self.people is None:
            joints = (self.model.predict(depths) if self.runtime is None
                      else self.model.predict(depths, runtime=self.runtime))
            if self.filter is not None:
                joints = self.filter.update(joints)
            return ([_pose_record(n, j, self.skeleton) for n, j in zip(names, joints)],
                    [j[None] for j in joints])
        joints, scores = self.people.predict(depths, return_scores=True)
        return ([_people_record(n, j, s, self.skeleton) for n, j, s in zip(names, joints, scores)],
                [j[~np.isnan(s)] for j, s in zip(joints, scores)])


def _predict(args, overlay):
    import json
    from pathlib import Path

    from .utils.io import atomic_write

    predictor = _Predictor(load_model(args.model), args.max_people, onnx=args.onnx)
    depth = read_depth_file(args.image, args.depth_scale)
    (record,), (skeletons,) = predictor.records([args.image], depth[None])
    text = json.dumps(record, indent=2)
    if args.out:
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text + "\n"))
        print(f"wrote {args.out}")
    else:
        print(text)
    if overlay:
        from .plotting import plot_pose

        # nobody found: the depth image alone (NaN joints draw nothing)
        first = skeletons[0] if len(skeletons) else np.full((predictor.skeleton.n_joints, 2),
                                                             np.nan)
        ax = plot_pose(depth, first, predictor.skeleton)
        for joints in skeletons[1:]:
            plot_pose(depth, joints, predictor.skeleton, ax=ax, show_depth=False)
        atomic_write(overlay, lambda tmp: ax.figure.savefig(tmp, dpi=100, bbox_inches="tight"))
        print(f"wrote {overlay}")


def _predict_stream(args):
    """One JSON line per frame, in order; the throughput on stderr (stdout stays JSON lines)."""
    import itertools
    import json
    import time

    from .datasets.sources import depth_stream
    from .utils.io import atomic_write

    try:
        n_frames, frames = depth_stream(args.stream, args.depth_scale)
    except ValueError as exc:
        raise _cli_words(exc) from None
    predictor = _Predictor(load_model(args.model), args.max_people,
                           args.fps if args.smooth else None, args.onnx)

    def records():
        while True:
            try:
                batch = list(itertools.islice(frames, args.batch_size))
            except ValueError as exc:
                raise _cli_words(exc) from None
            if not batch:
                return
            names, depths = zip(*batch)
            for record in predictor.records(names, np.stack(depths))[0]:
                yield json.dumps(record)

    start = time.perf_counter()
    if args.out:
        def write(tmp):
            with open(tmp, "w") as f:
                for line in records():
                    f.write(line + "\n")
        atomic_write(args.out, write)
    else:
        for line in records():
            print(line, flush=True)
    seconds = time.perf_counter() - start
    print(f"{n_frames} frames in {seconds:.2f} s: {n_frames / seconds:.1f} frames/s"
          + (f"; wrote {args.out}" if args.out else ""), file=sys.stderr)


def _add_export(subparsers):
    p = subparsers.add_parser(
        "export", help="write a model's networks as ONNX files",
        description="Write the two networks of a fitted StructPose (the FCN and the two-tower "
                    "network, batch norm folded) as ONNX files with a manifest; "
                    "`structpose predict --onnx DIR` runs them with ONNX Runtime. Needs the "
                    "onnx extra: pip install \"structpose[onnx]\".")
    p.add_argument("model", nargs="?", default=None,
                   help="model file (.structpose); default: the model shipped with structpose")
    p.add_argument("--onnx", required=True, metavar="DIR", help="folder to write the files to")
    p.add_argument("--force", action="store_true", help="replace an earlier export in DIR")
    p.set_defaults(run=_run_export)


def _run_export(args):
    from .export import MANIFEST, ONNX_FILES, export_onnx
    from .utils.io import Output

    with _claim(args, [Output("--onnx", args.onnx, folder=True,
                              contents=ONNX_FILES + (MANIFEST,))],
                {"model": _model_file(args.model)}):
        folder = export_onnx(load_model(args.model), args.onnx, overwrite=True)
    print(f"wrote {', '.join(str(folder / name) for name in ONNX_FILES + (MANIFEST,))}")


def _claim(args, outputs, inputs=None):
    """:func:`~structpose.utils.io.claim_outputs` for a command, kept for ``main``'s last line."""
    from .utils.io import claim_outputs

    args.claim = claim_outputs(outputs, inputs, force=getattr(args, "force", False))
    return args.claim


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised in the main thread so that every ``finally`` runs.

    ``signum`` is the signal's number; a command may set ``note`` (what an
    interrupted run leaves behind, e.g. a cache to resume from).
    """

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def _interrupted_line(args, exc):
    """``interrupted; wrote A; nothing written to B; NOTE``: what an interrupted command left."""
    parts = ["interrupted"]
    claim = getattr(args, "claim", None)
    if claim is not None and claim.paths is not None:
        written = claim.written()
        done = [str(p) for o, p in zip(claim.outputs, claim.paths) if o in written]
        untouched = [str(p) for o, p in zip(claim.outputs, claim.paths)
                     if not o.shared and o not in written]
        if done:
            parts.append("wrote " + ", ".join(done))
        if untouched:
            parts.append("nothing written to " + ", ".join(untouched))
    if getattr(exc, "note", None):
        parts.append(exc.note)
    return "; ".join(parts)


def build_parser():
    """The argument parser of the ``structpose`` command."""
    parser = argparse.ArgumentParser(
        prog="structpose",
        description="Human pose estimation from single depth images "
                    "(FCN proposals + tree pictorial structures learned by a latent structural SVM).")
    parser.add_argument("--version", action="version", version=f"structpose {__version__}")
    parser.add_argument("--traceback", action="store_true",
                        help="show the full traceback of errors (for bug reports)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in _COMMANDS:
        add(subparsers)
    return parser


_COMMANDS = [_add_demo, _add_train, _add_evaluate, _add_predict, _add_export, _add_preview,
             _add_render]


def main(argv=None):
    """Run the CLI; returns the process exit status.

    0 on success; 2 with one line on stderr for errors a user can fix (bad
    options, missing or unreadable files, data in the wrong units); 1 with
    one line naming the exception type for anything else (e.g. a
    :class:`~structpose.learners.qp.QPError` from the solver); 130 (SIGINT)
    or 143 (SIGTERM) with one line saying what was written, after the
    temporary files and locks are removed. ``structpose --traceback COMMAND
    ...`` re-raises instead, for bug reports. Bad command lines exit through
    argparse (``SystemExit(2)`` with the usage).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    # handlers only in the main thread (signal's rule); restored on return
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = ({s: signal.signal(s, _raise_interrupted) for s in signals}
                if threading.current_thread() is threading.main_thread() else {})
    try:
        return _run(args)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _run(args):
    """``args.run(args)`` with the exit status and one-line errors of :func:`main`."""
    try:
        args.run(args)
    except KeyboardInterrupt as exc:
        if args.traceback:
            raise
        print(f"structpose {args.command}: {_interrupted_line(args, exc)}", file=sys.stderr)
        return 128 + getattr(exc, "signum", signal.SIGINT)
    except (CLIError, ValueError, TypeError, ImportError, OSError) as exc:
        # What a user can fix: the command line, the files, the data.
        if args.traceback:
            raise
        print(f"structpose {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:
        # Anything else (a QPError from the structured SVM's solver, a bug):
        # still one line, with the type, and the way to the full story.
        if args.traceback:
            raise
        print(f"structpose {args.command}: error: {type(exc).__name__}: {_one_line(exc)} "
              "(run `structpose --traceback ...` for the full traceback)", file=sys.stderr)
        return 1
    return 0


def _one_line(exc):
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    return text or type(exc).__name__
