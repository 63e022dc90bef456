"""Generalisation to bodies the renderer never trains on (issue 14).

Fits ``StructPose(random_state=0)`` with every default on the demo's training
images (``DemoConfig`` ``DEFAULT``: 10,000 normal images, seed 0), or loads a fitted model (``--model``,
e.g. the demo's ``structpose_report/model.joblib``), and scores it on pairs of
test sets that differ only in their subjects: ``make_depth_poses(...,
bodies="training")`` and ``bodies="held_out"`` with the same seed, so each
pair shares its poses (every subject parameter of the held-out set lies
outside its training range: children and very tall people, thin and heavy
builds, broad or narrow trunks and limbs). The seeds are neither the demo's
test seed (1) nor the validation seed (12345): nothing is chosen from these
numbers.

For the FCN's arg-max and the full model it prints PDJ at 0.05-0.20, the
average, the share of gross errors (> 0.2 torso diameters) and the ratio of
the held-out PDJ@0.10 to the training bodies' one (issue 14 asks for >= 0.8 on
the normal sets).

Usage::

    python benchmarks/bench_generalisation.py                      # fits, about 5 min
    python benchmarks/bench_generalisation.py --model structpose_report/model.joblib
"""

import argparse
import time

import joblib
import numpy as np

from structpose import StructPose
from structpose.datasets import make_depth_poses
from structpose.demo import DEFAULT, cached_depth_poses
from structpose.metrics import PAPER_THRESHOLDS, gross_errors, pdj_curve

# (difficulty, seed) of each pair of test sets
TEST_SETS = (("normal", 777), ("hard", 778))


def _row(y_true, y_pred):
    _, pdj = pdj_curve(y_true, y_pred, PAPER_THRESHOLDS)
    gross = float(np.mean(gross_errors(y_true, y_pred)))
    return 100 * pdj, 100 * gross


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", help="a fitted StructPose (joblib); default: fit one")
    parser.add_argument("--n-test", type=int, default=200, help="images per test set")
    args = parser.parse_args()

    if args.model:
        model = joblib.load(args.model)
        # a saved model keeps its fitted stages' verbosity (the demo's shows bars)
        for stage in (model, model.proposer_, model.appearance_, model.structure_):
            stage.set_params(verbose=0)
        print(f"model: {args.model}")
    else:
        X, y = cached_depth_poses(DEFAULT.n_train, difficulty="normal", random_state=0, n_jobs=-1)
        start = time.perf_counter()
        model = StructPose(random_state=0).fit(X, y)
        print(f"model: StructPose(random_state=0) fitted on the demo's {len(X)} training images "
              f"in {time.perf_counter() - start:.0f} s")

    print(f"\n{'test set':28s} {'method':6s} {'PDJ@.05':>7s} {'@.10':>6s} {'@.15':>6s} "
          f"{'@.20':>6s} {'avg':>6s} {'gross':>6s}")
    ratios = {}
    for difficulty, seed in TEST_SETS:
        at_10 = {}
        for bodies in ("training", "held_out"):
            X_test, y_test = make_depth_poses(args.n_test, difficulty=difficulty, bodies=bodies,
                                              random_state=seed)
            predictions = {"FCN": model.proposer_.predict(X_test), "full": model.predict(X_test)}
            for method, pred in predictions.items():
                pdj, gross = _row(y_test, pred)
                at_10[bodies, method] = pdj[1]
                name = f"{difficulty}, {bodies} bodies"
                print(f"{name:28s} {method:6s} {pdj[0]:7.1f} {pdj[1]:6.1f} {pdj[2]:6.1f} "
                      f"{pdj[3]:6.1f} {pdj.mean():6.1f} {gross:5.1f}%", flush=True)
        for method in ("FCN", "full"):
            ratios[difficulty, method] = at_10["held_out", method] / at_10["training", method]
    print("\nheld-out / training bodies, PDJ@0.10: " + ", ".join(
        f"{difficulty} {method} {ratio:.2f}" for (difficulty, method), ratio in ratios.items()))


if __name__ == "__main__":
    main()
