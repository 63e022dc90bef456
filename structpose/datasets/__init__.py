"""Datasets: the embedded synthetic depth renderer and loaders for K2HPD and ITOP.

The loaders return ``(X, y)``: ``X`` float32 depth images ``(n_samples, height, width)``
(0 = no reading) and ``y`` float64 joints ``(n_samples, n_joints, 3)`` as
``(u, v, depth)`` with ``u`` the column and ``v`` the row in pixels.

Streaming datasets (:class:`DepthDataset`) give the same arrays by sample, on
demand, and estimators accept them in place of ``X``: :class:`ArrayDataset`
(arrays in memory), :class:`NpyDataset` (a folder written by
:func:`save_dataset` or :func:`render_dataset`), :class:`K2HPDDataset` and
:class:`ITOPDataset` (the released files, read lazily, in metres).
"""

from .base import ArrayDataset, DepthDataset
from .disk import NpyDataset, render_dataset, save_dataset
from .loaders import K2HPD_FILE_ORDER, ITOPDataset, K2HPDDataset, load_itop, load_k2hpd
from .scenes import make_depth_sequences, make_multi_person_poses
from .synthetic import make_depth_poses
from .unseen import make_unseen_depth_poses

__all__ = ["make_depth_poses", "make_multi_person_poses", "make_depth_sequences",
           "make_unseen_depth_poses", "load_k2hpd", "load_itop",
           "K2HPD_FILE_ORDER",
           "DepthDataset", "ArrayDataset", "NpyDataset", "save_dataset", "render_dataset",
           "K2HPDDataset", "ITOPDataset"]
