"""Math for writing ``f``, ``g`` and ``h``: CasADi's symbolic functions under familiar names.

Write models with these (``from shields import symbolic as s; s.cos(x[2])``) so that the same source
is differentiated exactly by :mod:`shields.safety_model`.
"""

from casadi import (  # noqa: F401
    SX,
    atan2,
    cos,
    cosh,
    exp,
    fabs,
    fmax,
    fmin,
    horzcat,
    log,
    sin,
    sinh,
    sqrt,
    tan,
    tanh,
    vertcat,
)

abs = fabs


def zeros(rows: int, cols: int = 1) -> SX:
    """A dense symbolic zero matrix to fill, e.g. ``g = zeros(n, m); g[3, 0] = 1``."""
    return SX.zeros(rows, cols)


def matrix(rows: list) -> SX:
    """Build a symbolic matrix from nested lists of expressions or numbers."""
    return vertcat(*[horzcat(*row) for row in rows])
