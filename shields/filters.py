"""The filter stage of the shield core as one strategy: the :class:`Filter` protocol and the QP filter.

:class:`~shields.core.ShieldCore` runs one pipeline for every shield (validation of the request, the
state read from ``info``, the stale-state guard, the rows ``A u ≤ b`` of T eq. 4.37–4.40 with the margin
and the row hook, the test that they can be solved, the invalid-state path, the ``shield_*`` info keys,
the record of certified actions). Only the last stage differs between shields: *what* is solved at
those rows. That stage is a :class:`Filter`::

    request ─► rows (h, A, b) at (x, p) ─► Filter.filter(u_req, A, b, x, p) ─► (u, status, slack)

* :class:`QPFilter` (this module): the CBF-QP ``min ‖u − u_req‖²_W  s.t.  A u ≤ b,  u in the box``
  (T eq. 3.44 / 4.38), with the lexicographic relaxation and the backends of :mod:`shields.qp`;
  batches go through :func:`shields.batch.solve_batch`.
* :class:`~shields.learning.cone.ConeFilter`: the chance-constrained SOCP of a learned residual
  (``aᵀū − β‖Lᵀū‖ ≥ 0`` per row, T ch. 5; Castañeda et al. 2021), used by
  :class:`~shields.learning.GPCBFShield` and :class:`~shields.learning.VectorGPCBFShield`.
* :class:`~shields.learning.shields.switching.SwitchingConeFilter`: the same cones at the active
  region's residual, with the region's input box and soft CLF cones (T ch. 6), used by
  :class:`~shields.learning.SwitchingGPShield` and its vector version.

A filter may add info keys of its own (:attr:`Filter.info_keys`): :meth:`Filter.step_info` gives their
values for a solved step, :meth:`Filter.invalid_info` those of a step that took the invalid-data path
(NaN or a neutral value). A filter never sees invalid data: the core tests the rows first
(:func:`shields.core.rows_finite`) and applies the declared fallback where they cannot be solved.

Example:
    >>> import numpy as np
    >>> from shields.filters import Filter, QPFilter
    >>> qp = QPFilter(np.array([-1.0]), np.array([1.0]))
    >>> isinstance(qp, Filter)
    True
    >>> res = qp.filter(np.array([0.9]), np.array([[1.0]]), np.array([0.5]), np.zeros(1), None)
    >>> float(res.u[0]), res.status.value
    (0.5, 'optimal')
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from shields.backends import Status
from shields.batch import BatchResult, solve_batch
from shields.qp import FilterResult
from shields.qp import QPFilter as _QPSolver
from shields.typing import FloatArray

__all__ = ["BatchStep", "Filter", "FilterStep", "QPFilter"]


class FilterStep(Protocol):
    """What :meth:`Filter.filter` returns for one state."""

    #: the filtered action ``(m,)`` (float64; the core casts it to the action dtype)
    u: np.ndarray
    #: ``optimal`` (certified), ``relaxed`` (least violation) or ``solver_error`` (not certified)
    status: Status
    #: the largest row violation of ``u`` (0 when optimal), in the rows' units
    slack: float


class BatchStep(Protocol):
    """What :meth:`Filter.filter_batch` returns for ``N`` states."""

    #: ``(N, m)`` filtered actions
    u: np.ndarray
    #: ``(N,)`` slacks
    slack: np.ndarray

    @property
    def status_names(self) -> np.ndarray:
        """``(N,)`` status strings (an object array of Python strings)."""
        ...


@runtime_checkable
class Filter(Protocol):
    """The filter stage of :class:`~shields.core.ShieldCore` (see the module docstring).

    A filter holds the input box it enforces (``u_low``, ``u_high``: within the core's box, action
    space ∩ model bounds) and solves at rows that the core has checked: finite and within the float
    range after the margin and the row hook. It may keep solver state between calls (warm starts, a
    persistent conic solver) but no memory of the episode: the core records certified actions.
    """

    u_low: np.ndarray
    u_high: np.ndarray
    #: the info keys :meth:`step_info` and :meth:`invalid_info` add (besides the core's ``shield_*``)
    info_keys: tuple[str, ...]

    def filter(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: FloatArray | None
    ) -> FilterStep:
        """The filtered action for the request ``u_req (m,)`` at rows ``A (k, m)``, ``b (k,)`` built at
        the valid state ``(x, p)``."""
        ...

    def filter_batch(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, X: np.ndarray, P: FloatArray | None
    ) -> BatchStep:
        """:meth:`filter` for ``N`` states: ``u_req (N, m)``, ``A (N, k, m)``, ``b (N, k)``, ``X (N, n)``,
        ``P (N, q)`` or ``None``."""
        ...

    def step_info(self, result: Any, n: int | None) -> dict[str, Any]:
        """The values of :attr:`info_keys` for ``result`` (``n``: ``None`` for one state, else the
        batch size)."""
        ...

    def invalid_info(self, n: int | None) -> dict[str, Any]:
        """The values of :attr:`info_keys` for a step that took the invalid-data path (``n`` as in
        :meth:`step_info`)."""
        ...


class QPFilter(_QPSolver):
    """The CBF-QP as a :class:`Filter`: :class:`shields.qp.QPFilter` (backends, row scaling, request box,
    lexicographic relaxation; see there for the arguments) with the batch solve of
    :func:`shields.batch.solve_batch` (one native call, or the closed forms without a compiler).
    It adds no info keys."""

    info_keys: tuple[str, ...] = ()

    def filter(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: FloatArray | None
    ) -> FilterResult:
        """:meth:`shields.qp.QPFilter.solve` (the state is not needed: the rows carry it)."""
        return self.solve(u_req, A, b)

    def filter_batch(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, X: np.ndarray, P: FloatArray | None
    ) -> BatchResult:
        """:func:`shields.batch.solve_batch` of the ``N`` QPs."""
        return solve_batch(self, u_req, A, b)

    def step_info(self, result: Any, n: int | None) -> dict[str, Any]:
        """No keys of its own."""
        return {}

    def invalid_info(self, n: int | None) -> dict[str, Any]:
        """No keys of its own."""
        return {}
