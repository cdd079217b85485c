"""CasADi modelling front end for nonlinear hierarchies (work in progress).

The symbolic front end (``Hierarchy``, ``bounded``, code-generated Jacobians)
is not implemented yet; :mod:`solver` is the numeric backend it will use.
"""

__all__: list[str] = []
