"""NIPM-HLSP: the nullspace interior-point method for hierarchical least-squares programs.

numpy + scipy only. Entry point :func:`solve`; data types :class:`Level`,
:class:`Options`, :class:`Result`.
"""

from .level import Level
from .nipm import solve
from .options import Options
from .result import LevelMultipliers, LevelResult, Result
from .threads import single_blas_thread
from .warm_start import WarmStart

__all__ = ["Level", "Options", "Result", "LevelResult", "LevelMultipliers", "solve",
           "single_blas_thread", "WarmStart"]
