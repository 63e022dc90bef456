"""Temporal smoothing on rendered depth video: the One Euro filter against per-frame predictions.

Renders motion sequences (``make_depth_sequences``, normal difficulty, 30
frames/s): validation sequences (seed 21) on which the filter's
``min_cutoff`` and ``beta`` are chosen (the least jitter among the settings
whose mean PDJ over the paper's thresholds is at least the raw predictions'), and test sequences (seed 22) on which nothing is chosen. The
shipped model predicts every frame on its own; the filter runs causally
over each sequence's predictions. It prints PDJ at the paper's thresholds,
the mean 3-D joint error and the jitter (mean norm of the joints' second
difference between frames, in cm; the ground truth's own is printed
beside it) for the raw and the smoothed joints.

Run::

    .venv/bin/python benchmarks/bench_temporal.py               # about 3 minutes on 2 cores
    .venv/bin/python benchmarks/bench_temporal.py --n-val 4 --n-test 4 --n-frames 60
"""

import argparse
import itertools

import numpy as np

from structpose.datasets import make_depth_sequences
from structpose.metrics import PAPER_THRESHOLDS, pdj_curve
from structpose.pretrained import load_pretrained
from structpose.temporal import smooth_joints

MIN_CUTOFFS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
BETAS = (0.0, 0.3, 1.0, 3.0, 10.0, 30.0)


def predict(model, X):
    n, t = X.shape[:2]
    return model.predict(X.reshape(n * t, *X.shape[2:])).reshape(n, t, -1, 3)


def smooth(pred, camera, fps, **params):
    return np.stack([smooth_joints(sequence, camera, fps=fps, **params) for sequence in pred])


def scores(y, pred, camera):
    """PDJ at the paper's thresholds, mean 3-D error (cm) and jitter (cm)."""
    flat_y, flat_pred = y.reshape(-1, *y.shape[2:]), pred.reshape(-1, *pred.shape[2:])
    _, pdj = pdj_curve(flat_y, flat_pred, PAPER_THRESHOLDS)
    error = 100 * np.linalg.norm(camera.to_world(pred) - camera.to_world(y), axis=-1).mean()
    return pdj, error, jitter(pred, camera)


def jitter(joints, camera):
    world = camera.to_world(joints)
    return 100 * np.linalg.norm(np.diff(world, n=2, axis=1), axis=-1).mean()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-val", type=int, default=8)
    parser.add_argument("--n-test", type=int, default=12)
    parser.add_argument("--n-frames", type=int, default=90)
    args = parser.parse_args()
    model = load_pretrained()

    def render(n, seed):
        return make_depth_sequences(n, args.n_frames, difficulty="normal", return_info=True,
                                    random_state=seed, n_jobs=-1)

    X, y, info = render(args.n_val, 21)
    camera, fps = info.camera, info.fps
    raw = predict(model, X)
    print(f"validation: {args.n_val} sequences of {args.n_frames} frames at {fps:g} frames/s "
          "(seed 21)")
    print(f"{'min_cutoff':>10} {'beta':>5} {'avg PDJ':>7} {'error cm':>8} {'jitter cm':>9}")
    pdj, error, shake = scores(y, raw, camera)
    print(f"{'raw':>10} {'':>5} {100 * pdj.mean():7.2f} {error:8.3f} {shake:9.2f}")
    floor, best = pdj.mean(), None
    for min_cutoff, beta in itertools.product(MIN_CUTOFFS, BETAS):
        pdj, error, shake = scores(y, smooth(raw, camera, fps, min_cutoff=min_cutoff, beta=beta),
                                   camera)
        print(f"{min_cutoff:10.2f} {beta:5.1f} {100 * pdj.mean():7.2f} {error:8.3f} "
              f"{shake:9.2f}")
        if pdj.mean() >= floor and (best is None or shake < best[0]):
            best = shake, min_cutoff, beta
    if best is None:
        raise SystemExit("every setting loses validation accuracy")
    _, min_cutoff, beta = best
    print(f"chosen on validation: min_cutoff={min_cutoff}, beta={beta}\n")

    X, y, info = render(args.n_test, 22)
    raw = predict(model, X)
    smoothed = smooth(raw, camera, fps, min_cutoff=min_cutoff, beta=beta)
    print(f"test: {args.n_test} sequences of {args.n_frames} frames (seed 22); shipped model; "
          f"ground truth's own jitter {jitter(y, camera):.2f} cm")
    header = " ".join(f"{'PDJ@' + format(a, '.2f'):>8}" for a in PAPER_THRESHOLDS)
    print(f"{'joints':<9} {header} {'avg':>6} {'error cm':>8} {'jitter cm':>9}")
    for name, pred in (("raw", raw), ("smoothed", smoothed)):
        pdj, error, shake = scores(y, pred, camera)
        print(f"{name:<9} " + " ".join(f"{100 * p:8.1f}" for p in pdj)
              + f" {100 * pdj.mean():6.2f} {error:8.2f} {shake:9.2f}")


if __name__ == "__main__":
    main()
