"""Structural SVM learners (scikit-learn estimators) and their QP layer.

All learners minimise ``0.5 ||w||^2 + C sum_i xi_i`` (margin rescaling) subject
to the model's lower bounds; see :mod:`structpose.learners.base`.
"""

from .base import BaseSSVM
from .base import SolverState
from .cutting_plane import NSlackSSVM, OneSlackSSVM
from .dual_cd import DualCoordinateSSVM
from .frank_wolfe import FrankWolfeSSVM
from .latent import LatentSSVM
from .qp import QP_SOLVERS, QPError, QPFallbackWarning, QPResult, solve_qp
from .subgradient import SubgradientSSVM

__all__ = ["BaseSSVM", "SolverState", "DualCoordinateSSVM", "NSlackSSVM", "OneSlackSSVM",
           "FrankWolfeSSVM", "SubgradientSSVM",
           "LatentSSVM", "QP_SOLVERS", "QPError", "QPFallbackWarning", "QPResult", "solve_qp"]
