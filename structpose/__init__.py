"""structpose: human pose estimation from single depth images.

The estimators are imported lazily (``from structpose import StructPose``
works), so that ``import structpose`` does not import torch.
"""

__version__ = "0.1.0"

from .camera import ITOP_CAMERA, KINECT_V2, KINECT_V2_HALF, DepthCamera  # noqa: E402
from .skeleton import ITOP, K2HGD, Skeleton  # noqa: E402

_LAZY = {"StructPose": "pipeline", "PictorialStructureSVM": "pictorial_svm",
         "StructuredBagging": "ensemble", "PartProposer": "fcn", "PartAppearance": "appearance",
         "Proposals": "proposals", "save": "model_io", "load": "model_io",
         "load_pretrained": "pretrained", "MultiPersonPose": "multi_person"}

__all__ = ["__version__", "Skeleton", "K2HGD", "ITOP", "DepthCamera", "KINECT_V2",
           "KINECT_V2_HALF", "ITOP_CAMERA"] + sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'structpose' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
