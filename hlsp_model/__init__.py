"""CasADi modelling front end for nonlinear hierarchical least-squares control.

Declare unknowns, parameters and prioritised levels of CasADi constraints, then
compile them into one stacked evaluation that returns the linearised hierarchy
as a list of :class:`solver.Level`::

    import casadi as ca
    import hlsp_model as hm

    h = hm.Hierarchy()
    q = h.variable("q", 3)
    target = h.parameter("target", 2)
    h.add_level(hm.bounded(-2.0, q, 2.0), name="joint limits")
    h.add_level(fk(q) == target, name="reach")
    h.add_level(q == 0, name="rest")
    prob = h.compile(codegen=True)          # or False (SX virtual machine), or "auto"
    levels = prob.linearize(u, {"target": [2.5, 1.0]})

Modules: :mod:`~hlsp_model.hierarchy` (declarations),
:mod:`~hlsp_model.constraints` (comparisons and ``bounded``),
:mod:`~hlsp_model.stacked` (the stacked SX function),
:mod:`~hlsp_model.compiled` (evaluation and linearisation),
:mod:`~hlsp_model.codegen` (C code generation and its cache).
"""

from .codegen import CodegenWarning, CompiledFunction, compile_function, default_cache_dir
from .compiled import CompiledHierarchy, VariableInfo
from .constraints import Bounded, ChainedComparisonError, bounded
from .hierarchy import Hierarchy, LevelSpec, Parameter, Variable

__all__ = ["Hierarchy", "bounded", "Bounded", "CompiledHierarchy", "VariableInfo", "Variable",
           "Parameter", "LevelSpec", "ChainedComparisonError", "CodegenWarning",
           "CompiledFunction", "compile_function", "default_cache_dir"]
