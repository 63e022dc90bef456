"""Several people per frame: the multi-person predictor, one skeleton per image, and an oracle.

Renders multi-person scenes (``make_multi_person_poses``, hard, one to three
people): a validation set (seed 11, with empty scenes of seed 14) on which
``min_score`` and ``body_radius`` of
:class:`~structpose.multi_person.MultiPersonPose` are chosen (the highest mAP
among the settings that find nobody in any empty scene, ties by fewer false
positives), and a test set (seed 12, empty scenes of seed 15) on which
nothing is chosen. Every method uses the
shipped single-person model unchanged:

- ``single``: ``model.predict``, one skeleton per image;
- ``multi``: ``MultiPersonPose`` with the validation's choice;
- ``unrefined``: the same with ``refine=False`` (no second look);
- ``oracle``: given each person's true segmentation (the renderer's person
  map), the image with every other person's pixels erased to no reading,
  predicted once per person.

It prints ITOP-style mAP at 10 cm (:func:`structpose.metrics.multi_person_scores`),
precision, PDJ@0.10 of matched people, misses, false positives and seconds
per image, then mAP by people per scene and each true person's share of
joints within 10 cm by how much of them is visible.

Run::

    .venv/bin/python benchmarks/bench_multi_person.py                # about 9 minutes on 2 cores
    .venv/bin/python benchmarks/bench_multi_person.py --n-val 40 --n-test 60 --n-empty 20
"""

import argparse
import itertools
import time

import numpy as np
from sklearn.frozen import FrozenEstimator

from structpose.datasets import make_multi_person_poses
from structpose.metrics import match_skeletons, multi_person_scores
from structpose.multi_person import MultiPersonPose
from structpose.pretrained import load_pretrained

MIN_SCORES = (0.05, 0.1, 0.15, 0.2, 0.3)
BODY_RADII = (0.15, 0.2, 0.25)


def oracle(model, X, info):
    """Each true person predicted on the image with the other people erased."""
    n, P = info.present.shape
    pred = np.full((n, P, 19, 3), np.nan)
    frames, people = np.nonzero(info.present)
    images = X[frames].copy()
    others = (info.person[frames] >= 0) & (info.person[frames] != people[:, None, None])
    images[others] = 0.0
    pred[frames, people] = model.predict(images)
    return pred


def row(name, scores, seconds):
    return (f"{name:<10} {100 * scores['map']:6.1f} {100 * scores['precision']:9.1f} "
            f"{100 * scores['pdj']:7.1f} {scores['misses']:6d} {scores['false_positives']:6d} "
            f"{seconds:8.3f}")


def timed(predict, X):
    start = time.perf_counter()
    pred = predict(X)
    return pred, (time.perf_counter() - start) / len(X)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-val", type=int, default=100)
    parser.add_argument("--n-test", type=int, default=200)
    parser.add_argument("--n-empty", type=int, default=200)
    args = parser.parse_args()
    model = load_pretrained()
    frozen = FrozenEstimator(model)

    def render(n, seed, people=(1, 3)):
        return make_multi_person_poses(n, n_people=people, difficulty="hard", return_info=True,
                                       random_state=seed, n_jobs=-1)

    X_val, y_val, info_val = render(args.n_val, 11)
    X_val_empty = render(args.n_empty, 14, people=(0, 0))[0]
    camera = info_val.camera
    print(f"validation: {args.n_val} hard scenes, 1-3 people (seed 11); {args.n_empty} empty "
          "scenes (seed 14)")
    print(f"{'min_score':>9} {'radius':>6} {'mAP':>6} {'false pos':>9} {'on empty':>8}")
    best = None
    for min_score, radius in itertools.product(MIN_SCORES, BODY_RADII):
        people = MultiPersonPose(frozen, min_score=min_score, body_radius=radius).fit(None)
        scores = multi_person_scores(y_val, people.predict(X_val), camera)
        ghosts = int((~np.isnan(people.predict(X_val_empty)).all(axis=(-2, -1))).sum())
        print(f"{min_score:9.2f} {radius:6.2f} {100 * scores['map']:6.1f} "
              f"{scores['false_positives']:9d} {ghosts:8d}")
        key = (scores["map"], -scores["false_positives"])
        if not ghosts and (best is None or key > best[0]):
            best = key, min_score, radius
    if best is None:
        raise SystemExit("every setting finds somebody in an empty validation scene")
    _, min_score, radius = best
    unrefined = MultiPersonPose(frozen, min_score=min_score, body_radius=radius,
                                refine=False).fit(None)
    print(f"chosen on validation: min_score={min_score}, body_radius={radius} (mAP "
          f"{100 * best[0][0]:.1f}; refine=False: "
          f"{100 * multi_person_scores(y_val, unrefined.predict(X_val), camera)['map']:.1f})\n")

    people = MultiPersonPose(frozen, min_score=min_score, body_radius=radius).fit(None)
    X, y, info = render(args.n_test, 12)
    X_empty = render(args.n_empty, 15, people=(0, 0))[0]
    single, t_single = timed(model.predict, X)
    multi, t_multi = timed(people.predict, X)
    plain, t_plain = timed(unrefined.predict, X)
    start = time.perf_counter()
    perfect = oracle(model, X, info)
    t_oracle = (time.perf_counter() - start) / len(X)
    print(f"test: {args.n_test} hard scenes, 1-3 people (seed 12), {info.n_people.sum()} people; "
          "shipped model")
    print(f"{'method':<10} {'mAP':>6} {'precision':>9} {'PDJ':>7} {'misses':>6} {'f.pos':>6} "
          f"{'s/image':>8}")
    results = {"single": (single[:, None], t_single), "multi": (multi, t_multi),
               "unrefined": (plain, t_plain), "oracle": (perfect, t_oracle)}
    for name, (pred, seconds) in results.items():
        print(row(name, multi_person_scores(y, pred, camera), seconds))
    empty = people.predict(X_empty)
    print(f"\nempty scenes ({args.n_empty}, seed 15): multi returns "
          f"{int((~np.isnan(empty).all(axis=(-2, -1))).sum())} skeletons, single "
          f"{args.n_empty} (one per image, by construction)")

    print("\nmAP by people per scene")
    print(f"{'people':>6} {'scenes':>6} " + " ".join(f"{name:>7}" for name in results))
    for k in (1, 2, 3):
        frames = info.n_people == k
        if frames.any():
            maps = [100 * multi_person_scores(y[frames], pred[frames], camera)["map"]
                    for pred, _ in results.values()]
            print(f"{k:>6} {frames.sum():>6} " + " ".join(f"{m:7.1f}" for m in maps))

    print("\neach person's share of joints within 10 cm, by visible joints")
    bins = ((0, 10), (10, 16), (16, 20))
    print(f"{'visible':>7} {'people':>6} " + " ".join(f"{name:>7}" for name in results))
    shares = {name: [] for name in results}
    for name, (pred, _) in results.items():
        world_true, world_pred = camera.to_world(y), camera.to_world(pred)
        for frame in range(len(X)):
            present = info.present[frame]
            found = ~np.isnan(pred[frame]).all(axis=(-2, -1))
            share = np.zeros(present.sum())
            rows, cols = match_skeletons(world_true[frame, present], world_pred[frame, found])
            errors = np.linalg.norm(world_true[frame, present][rows]
                                    - world_pred[frame, found][cols], axis=-1)
            share[rows] = (errors < 0.10).mean(axis=1)
            shares[name].append(share)
    visible = info.visible[info.present].sum(axis=1)
    for low, high in bins:
        chosen = (visible >= low) & (visible < high)
        values = [100 * np.concatenate(shares[name])[chosen].mean() for name in results]
        print(f"{low:>3}-{high - 1:<3} {chosen.sum():>6} " + " ".join(f"{v:7.1f}" for v in values))


if __name__ == "__main__":
    main()
