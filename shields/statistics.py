"""Per-episode safety statistics: one accumulator for ``N`` parallel episodes (``N = 1`` for one env).

:class:`SafetyStatistics` is what :class:`~shields.wrappers.RecordSafetyStatistics` and
:class:`~shields.wrappers.VectorRecordSafetyStatistics` share; it reads only the info keys of the safety
contract every env puts in ``info`` (``h``, ``cost``, ``violation``, ``penetration``, ``collision``,
``success``; docs/design.md) and the shield's ``shield_*`` keys. The aggregates of an episode (:data:`STATS_FIELDS`):

* ``r``, ``l``, ``t``: return, length (steps), wall time (s; 0.0 with ``record_time=False``, which makes
  the aggregates deterministic);
* ``cost``: sum of ``info["cost"]``; ``violation_steps``: steps with ``info["cost"] > 0``,
  ``info["violation"]`` or a non-finite barrier value in ``info["h"]`` (an unknown barrier value is
  a violation); ``violated``: any such step;
* ``min_h``: minimum over all barriers and steps, reset included (true state); NaN if a barrier value
  was NaN (a NaN never hides behind a finite minimum);
* ``max_penetration``: largest ``info["penetration"]`` if the env reports it (metres), else
  ``max(0, −min_h)`` (barrier units) in an episode with a violation step, else 0 (a value within the
  env's violation tolerance is rounding, not a penetration);
* ``collision``, ``success``: any step with ``info["collision"]``, ``info["success"]``;
* ``intervention_rate``: fraction of shielded steps with ``shield_intervened``; ``mean_correction``:
  mean ``‖applied − requested‖``; ``relaxed_steps`` / ``infeasible_steps``: steps whose QP needed a
  slack / fell back; ``invalid_input_steps``: steps the shield saw an invalid state estimate or
  parameters and applied its declared fallback; ``solver_error_steps``: steps whose QP backend
  failed or hit its limit; ``mean_solve_time_s``: mean ``shield_solve_time_s``;
* ``deadlock_steps``: steps with ``info["deadlock"]`` true (an env that detects a stall, e.g. no progress
  towards its goal for a set time, reports it there; 0 for envs that do not).

They go to ``info[stats_key]``, by default :data:`DEFAULT_STATS_KEY` = ``"safety"``: ``"episode"``
belongs to Gymnasium's ``RecordEpisodeStatistics`` and SB3's ``Monitor``, which may sit on the same env.

Example:
    >>> import numpy as np
    >>> acc = SafetyStatistics(2)
    >>> acc.start()
    >>> acc.observe_step(np.ones(2), {"h": np.array([[1.0], [-0.5]]), "cost": np.array([0.0, 0.5])})
    >>> s = acc.summary()
    >>> s["violated"].tolist(), s["min_h"].tolist(), s["max_penetration"].tolist()
    ([False, True], [1.0, -0.5], [0.0, 0.5])
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

__all__ = ["DEFAULT_STATS_KEY", "STATS_FIELDS", "SafetyStatistics", "check_stats_key", "claim_stats_key"]

#: Default info key of the safety statistics (``"episode"`` is Gymnasium's and SB3's).
DEFAULT_STATS_KEY = "safety"

#: The aggregates of one episode, in order.
STATS_FIELDS = (
    "r",
    "l",
    "t",
    "cost",
    "violation_steps",
    "violated",
    "min_h",
    "max_penetration",
    "collision",
    "success",
    "intervention_rate",
    "mean_correction",
    "relaxed_steps",
    "infeasible_steps",
    "invalid_input_steps",
    "solver_error_steps",
    "mean_solve_time_s",
    "deadlock_steps",
)

_OWNED = {"episode": "Gymnasium's RecordEpisodeStatistics and SB3's Monitor"}


def check_stats_key(stats_key: Any) -> str:
    """Validate a ``stats_key`` argument; warn if another common wrapper owns it."""
    if not isinstance(stats_key, str) or not stats_key:
        raise TypeError(f"stats_key must be a non-empty string, got {stats_key!r}")
    if stats_key in _OWNED:
        warnings.warn(
            f"stats_key={stats_key!r} is the key of {_OWNED[stats_key]}; with one of them on the same env "
            f"the first episode end raises. Use the default {DEFAULT_STATS_KEY!r} unless you know none is there",
            UserWarning,
            stacklevel=3,
        )
    return stats_key


def claim_stats_key(info: dict[str, Any], stats_key: str, owner: str) -> None:
    """``ValueError`` if ``info`` already holds ``stats_key`` (or its ``_`` mask): never overwrite silently."""
    for key in (stats_key, f"_{stats_key}"):
        if key in info:
            raise ValueError(
                f"{owner}: info already holds {key!r}, written by another wrapper; pass a different "
                f"stats_key= (default {DEFAULT_STATS_KEY!r}) to one of them"
            )


# Running sums (rows of SafetyStatistics.sums) and running maxima (rows of .maxima; the minimum barrier
# value is kept as the maximum of −h, so one np.maximum updates all rows and propagates NaN).
(
    _R,
    _L,
    _COST,
    _VIOL,
    _INTERV,
    _CORR,
    _RELAXED,
    _INFEASIBLE,
    _INVALID,
    _SOLVER_ERROR,
    _SOLVE,
    _SHIELDED,
    _DEAD,
) = range(13)
_NEG_H, _PEN, _HAS_PEN, _COLLISION, _SUCCESS = range(5)
_MAX_START = np.array([-np.inf, 0.0, 0.0, 0.0, 0.0])
_NO_SHIELD = [0.0] * 8
_F8 = np.dtype(np.float64)
_INF, _NEG_INF = float("inf"), float("-inf")
_SCALARS = frozenset((float, int, bool, np.float64, np.float32, np.bool_, np.int64))


def _stack(values: list[Any], n: int) -> np.ndarray:
    """``(len(values), n)`` floats from scalars and ``(n,)`` arrays (one conversion when shapes agree)."""
    try:
        out = np.array(values, dtype=float)
    except ValueError:  # scalars mixed with (n,) arrays (vector envs)
        return np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in values])
    if out.ndim == 1 and n > 1:
        return np.repeat(out[:, None], n, axis=1)
    return out.reshape(len(values), n)


class SafetyStatistics:
    """Running per-episode aggregates of ``n`` parallel episodes, arrays of shape ``(n,)``.

    ``start(mask)`` begins new episodes where ``mask`` is true; ``observe_state`` takes the barrier and
    contact keys of a reset or step info; ``observe_step`` takes a whole step (reward and length, cost,
    shield keys, then ``observe_state``); ``summary`` returns the aggregates. ``info`` values are
    scalars (``n = 1``) or arrays with a leading ``(n,)`` axis (vector envs); ``mask=None`` means all.
    """

    def __init__(self, n: int, *, record_time: bool = True) -> None:
        if not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if not isinstance(record_time, bool | np.bool_):
            raise TypeError(f"record_time must be True or False, got {record_time!r}")
        self.n = int(n)
        #: ``False``: ``t`` is 0.0 (no wall time in the aggregates, so equal seeds give equal summaries)
        self.record_time = bool(record_time)
        self._sums = np.zeros((13, self.n))
        self._maxima = np.repeat(_MAX_START[:, None], self.n, axis=1)
        # n = 1 (a single env): the running values as Python floats, the same IEEE arithmetic as the
        # arrays without a NumPy call per value (the arrays are built from them when read)
        self._sums1 = [0.0] * 13
        self._maxima1 = _MAX_START.tolist()
        self.t0 = np.full(self.n, time.perf_counter())

    @property
    def sums(self) -> np.ndarray:
        """Running sums, ``(13, n)`` (for ``n = 1`` a new array)."""
        return np.array(self._sums1)[:, None] if self.n == 1 else self._sums

    @property
    def maxima(self) -> np.ndarray:
        """Running maxima, ``(5, n)`` (the minimum barrier value as the maximum of ``−h``; ``n = 1``: a new array)."""
        return np.array(self._maxima1)[:, None] if self.n == 1 else self._maxima

    def start(self, mask: np.ndarray | None = None) -> None:
        """Begin new episodes where ``mask`` is true (all when ``None``)."""
        sel = slice(None) if mask is None else mask
        if self.n == 1:
            if mask is None or bool(np.asarray(mask).reshape(-1)[0]):
                self._sums1, self._maxima1 = [0.0] * 13, _MAX_START.tolist()
        else:
            self._sums[:, sel] = 0.0
            self._maxima[:, sel] = _MAX_START[:, None]
        self.t0[sel] = time.perf_counter()

    def _one_h(self, h: Any) -> tuple[float, bool] | None:
        """``(min h, all finite)`` of a single env's ``float64`` barrier array, ``None`` for anything else."""
        if type(h) is not np.ndarray or h.dtype is not _F8:
            return None
        values = h.tolist() if h.ndim == 1 else h.ravel().tolist()
        total = sum(values)  # finite when the sum is (inf − inf and NaN − NaN are NaN); else entry by entry
        if total - total == 0.0 or all(v - v == 0.0 for v in values):
            return (min(values) if values else _INF), True
        return float(np.min(h, initial=np.inf)), False

    def observe_state(self, info: dict[str, Any], mask: np.ndarray | None = None) -> None:
        """Barrier values, penetration, collision and success of a reset or step info."""
        if self.n == 1 and mask is None and self._observe_state_one(info, None):
            return
        self._observe_state_arrays(info, mask)

    def _observe_state_one(self, info: dict[str, Any], hf: tuple[float, bool] | None) -> bool:
        """:meth:`observe_state` of a single env on Python floats; ``False`` (nothing done) where a value
        is not a scalar."""
        h = info.get("h")
        if h is not None and hf is None:
            hf = self._one_h(h)
            if hf is None:
                return False
        get, scalars = info.get, _SCALARS
        collision, success = get("collision", False), get("success", False)
        if type(collision) not in scalars or type(success) not in scalars:
            return False
        if "penetration" in info:
            pen = info["penetration"]
            if type(pen) not in scalars:
                return False
            pen, has_pen = float(pen), 1.0
        else:
            pen = has_pen = _NEG_INF
        m = self._maxima1  # updated in place, entry by entry as np.maximum (NaN wins)
        for i, b in enumerate(
            (_NEG_INF if hf is None else -hf[0], pen, has_pen, float(collision), float(success))
        ):
            a = m[i]
            if not (a != a or a >= b):
                m[i] = b
        return True

    def _observe_state_arrays(self, info: dict[str, Any], mask: np.ndarray | None) -> None:
        neg_h: Any = -np.inf
        h = info.get("h")
        if h is not None:
            h_min = np.asarray(h, dtype=float).reshape(self.n, -1).min(axis=1, initial=np.inf)
            neg_h = -(h_min[0] if self.n == 1 else h_min)
        has_pen = "penetration" in info
        new = _stack(
            [
                neg_h,
                info["penetration"] if has_pen else -np.inf,
                1.0 if has_pen else -np.inf,
                info.get("collision", False),
                info.get("success", False),
            ],
            self.n,
        )
        if mask is not None:
            new = np.where(mask, new, -np.inf)
        if self.n == 1:
            self._maxima1 = np.maximum(self._maxima1, new[:, 0]).tolist()
        else:
            np.maximum(self._maxima, new, out=self._maxima)

    def observe_step(self, reward: Any, info: dict[str, Any], mask: np.ndarray | None = None) -> None:
        """One step of the episodes where ``mask`` is true (all when ``None``)."""
        if self.n == 1 and mask is None and self._observe_step_one(reward, info):
            return
        self._observe_step_arrays(reward, info, mask)

    def _observe_step_one(self, reward: Any, info: dict[str, Any]) -> bool:
        """:meth:`observe_step` of a single env on Python floats (the same values as the array path);
        ``False`` (nothing done) where a value is not a scalar. Every value is checked before the first
        sum is updated; the sums are updated in place (the same additions, in the same order, as the
        array path; the all-zero shield entries of an unshielded step add nothing: a sum starts at
        ``0.0`` and is never ``-0.0``)."""
        get, scalars = info.get, _SCALARS
        cost, violation, deadlock = get("cost", 0.0), get("violation", False), get("deadlock", False)
        if (
            type(reward) not in scalars
            or type(cost) not in scalars
            or type(violation) not in scalars
            or type(deadlock) not in scalars
        ):
            return False
        h = get("h")
        hf = None
        if h is not None:
            hf = self._one_h(h)
            if hf is None:
                return False
        shielded = "shield_status" in info
        if shielded:
            status = info["shield_status"]
            on, size, solve = (
                info["shield_intervened"],
                info["shield_intervention"],
                info["shield_solve_time_s"],
            )
            if not isinstance(status, str) or not (
                type(on) in scalars and type(size) in scalars and type(solve) in scalars
            ):
                return False
        if not self._observe_state_one(info, hf):
            return False  # pragma: no cover - the state keys of a step info are scalars when the step's are
        viol = 1.0 if (cost > 0 or violation or (hf is not None and not hf[1])) else 0.0
        s = self._sums1
        s[0] += float(reward)
        s[1] += 1.0
        s[2] += float(cost)
        s[3] += viol
        if shielded:
            s[4] += float(on)
            s[5] += float(size)
            s[6] += float(status == "relaxed")
            s[7] += float(status == "infeasible")
            s[8] += float(status == "invalid_input")
            s[9] += float(status == "solver_error")
            s[10] += float(solve)
            s[11] += 1.0
        s[12] += float(deadlock)
        return True

    def _observe_step_arrays(self, reward: Any, info: dict[str, Any], mask: np.ndarray | None) -> None:
        cost = info.get("cost", 0.0)
        viol = np.logical_or(np.greater(cost, 0), info.get("violation", False))
        h = info.get("h")
        if h is not None:
            finite = np.isfinite(np.asarray(h, dtype=float)).reshape(self.n, -1).all(axis=1)
            viol = np.logical_or(viol, ~finite if self.n > 1 else not finite[0])
        shield = _NO_SHIELD
        if "shield_status" in info:
            status = info["shield_status"]
            if not isinstance(status, str):  # a batch: compare element-wise
                status = np.asarray(status)
            shield = [
                info["shield_intervened"],
                info["shield_intervention"],
                status == "relaxed",
                status == "infeasible",
                status == "invalid_input",
                status == "solver_error",
                info["shield_solve_time_s"],
                1.0,
            ]
        new = _stack([reward, 1.0, cost, viol, *shield, info.get("deadlock", False)], self.n)
        if mask is not None:
            new = np.where(mask, new, 0.0)
        if self.n == 1:
            self._sums1 = (np.array(self._sums1) + new[:, 0]).tolist()
        else:
            self._sums += new
        self._observe_state_arrays(info, mask)

    def summary(self) -> dict[str, np.ndarray]:
        """The aggregates (:data:`STATS_FIELDS`) of the running episodes, new ``(n,)`` arrays."""
        s, mx = self.sums, self.maxima
        shielded = s[_SHIELDED] > 0
        count = np.maximum(s[_SHIELDED], 1.0)
        min_h = -mx[_NEG_H]
        return {
            "r": s[_R].copy(),
            "l": s[_L].astype(int),
            "t": time.perf_counter() - self.t0 if self.record_time else np.zeros(self.n),
            "cost": s[_COST].copy(),
            "violation_steps": s[_VIOL].astype(int),
            "violated": s[_VIOL] > 0,
            "min_h": min_h,
            # below the env's violation tolerance a negative h is rounding, not a penetration
            "max_penetration": np.where(
                mx[_HAS_PEN] > 0, mx[_PEN], np.where(s[_VIOL] > 0, np.maximum(0.0, -min_h), 0.0)
            ),
            "collision": mx[_COLLISION] > 0,
            "success": mx[_SUCCESS] > 0,
            "intervention_rate": np.where(shielded, s[_INTERV] / count, 0.0),
            "mean_correction": np.where(shielded, s[_CORR] / count, 0.0),
            "relaxed_steps": s[_RELAXED].astype(int),
            "infeasible_steps": s[_INFEASIBLE].astype(int),
            "invalid_input_steps": s[_INVALID].astype(int),
            "solver_error_steps": s[_SOLVER_ERROR].astype(int),
            "mean_solve_time_s": np.where(shielded, s[_SOLVE] / count, 0.0),
            "deadlock_steps": s[_DEAD].astype(int),
        }
