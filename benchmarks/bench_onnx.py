"""Seconds per image of the shipped model with its networks in torch and in ONNX Runtime.

Exports the shipped model's networks (``structpose.export.export_onnx``) to a
temporary folder, then times, on ``--n-images`` hard rendered images (seed
5) after one warm-up call each: the FCN's heat maps alone
(``PartProposer.predict_heatmaps``, flip-averaged as by default) and the whole
``StructPose.predict``, with the torch networks and with
``runtime=OnnxRuntime(folder)``. It prints seconds per image, the ratio
torch / ONNX Runtime measured in the same run, and the largest difference of
the predicted joints. Needs the onnx extra.

Run::

    .venv/bin/python benchmarks/bench_onnx.py                 # about a minute
    .venv/bin/python benchmarks/bench_onnx.py --n-images 256

The machine may be shared: compare the ratios.
"""

import argparse
import tempfile
import time

import numpy as np

from structpose.datasets import make_depth_poses
from structpose.export import OnnxRuntime, export_onnx
from structpose.pretrained import load_pretrained


def per_image(function, X, repeats=3):
    function(X[:8])          # warm-up: first calls compile kernels and plan the graphs
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        result = function(X)
        best = min(best, time.perf_counter() - start)
    return result, best / len(X)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-images", type=int, default=64)
    args = parser.parse_args()
    model = load_pretrained()
    X, _ = make_depth_poses(args.n_images, difficulty="hard", random_state=5, n_jobs=-1)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        runtime = OnnxRuntime(export_onnx(model, tmp)).check_model(model)
        print(f"export: {time.perf_counter() - start:.1f} s")
        rows = []
        for name, torch_fn, onnx_fn in (
                ("FCN heat maps", model.proposer_.predict_heatmaps,
                 lambda images: model.proposer_.predict_heatmaps(images, runtime=runtime)),
                ("StructPose.predict", model.predict,
                 lambda images: model.predict(images, runtime=runtime))):
            torch_out, torch_s = per_image(torch_fn, X)
            onnx_out, onnx_s = per_image(onnx_fn, X)
            rows.append((name, torch_s, onnx_s, np.abs(torch_out - onnx_out).max()))
    print(f"{args.n_images} hard images, shipped model, best of 3")
    print(f"{'':<20} {'torch s/img':>11} {'onnx s/img':>10} {'torch/onnx':>10} {'max diff':>9}")
    for name, torch_s, onnx_s, diff in rows:
        print(f"{name:<20} {torch_s:11.4f} {onnx_s:10.4f} {torch_s / onnx_s:9.2f}x {diff:9.1e}")


if __name__ == "__main__":
    main()
