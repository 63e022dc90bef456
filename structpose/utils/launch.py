"""Where this process stands in a ``torchrun`` job, read from its environment (torch-free)."""

import os

__all__ = ["torchrun_rank"]


def torchrun_rank():
    """``(rank, world_size)`` of this process in a ``torchrun`` job; ``(0, 1)`` outside one.

    ``torchrun`` sets ``RANK`` and ``WORLD_SIZE`` in every process it starts;
    the estimators read them before any torch import, to refuse what cannot
    work with replicas (a network cache) and to write from rank 0 only.
    """
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
