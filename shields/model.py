"""Control-affine models and barriers, written once, differentiated automatically.

A user describes the *nominal* model the shield may assume (the shield's *model*, control-affine as T eq. 3.1)::

    ẋ = f(x, p) + g(x, p) u,        u_low ≤ u ≤ u_high

and one or more barrier functions ``h(x, p)`` whose zero super-level set is the safe set. ``p`` is a
vector of per-episode (or per-step) parameters such as obstacle positions or the lead car's speed: it is
a symbolic input of the generated code, so one compiled function serves every episode.

The functions ``f``, ``g`` and ``h`` are plain Python callables that receive CasADi ``SX`` symbols and
return expressions built with :mod:`shields.symbolic` (a thin re-export of CasADi's math). Lie
derivatives of any order, the relative degree and the CBF constraint rows (T §3.3, §4.4; docs/shields.md) are derived from
these three definitions and nothing else; see :mod:`shields.safety_model`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

BarrierForm = Literal["cbf", "hocbf", "ecbf", "sampled"]

__all__ = ["Barrier", "BarrierForm", "ControlAffineModel", "ecbf_gains_from_cascade"]


def _as_float_tuple(name: str, values: Any, length: int | None = None) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if length is not None and arr.size != length:
        raise ValueError(f"{name} must have {length} entries, got {arr.size}: {values!r}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} must not contain NaN, got {values!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ControlAffineModel:
    """Nominal control-affine dynamics ``ẋ = f(x, p) + g(x, p) u`` (T eq. 3.1 form; docs/shields.md).

    Args:
        name: short identifier, used in error messages and in the code-generation cache key.
        state_dim: ``n``, length of the state vector ``x``.
        input_dim: ``m``, length of the input vector ``u``.
        f: callable ``(x, p) -> n`` expressions, the drift vector field.
        g: callable ``(x, p) -> n × m`` expression matrix (nested lists or a CasADi matrix).
        u_low: lower input bounds, length ``m`` (may be ``-inf``).
        u_high: upper input bounds, length ``m`` (may be ``+inf``).
        param_dim: length of the parameter vector ``p`` (0 if none).
        state_names, input_names, param_names: labels for plots, tables and error messages.
        input_weights: suggested diagonal ``W`` of the shield's QP ``‖u − u_req‖²_W`` in these input
            units (positive, length ``m``); a shield built with ``weights=None`` uses it. ``None``:
            identity. Useful when inputs are normalised but the QP should weigh physical units.
    """

    name: str
    state_dim: int
    input_dim: int
    f: Callable[[Any, Any], Any]
    g: Callable[[Any, Any], Any]
    u_low: Sequence[float]
    u_high: Sequence[float]
    param_dim: int = 0
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    param_names: tuple[str, ...] = ()
    input_weights: Sequence[float] | None = None

    def __post_init__(self) -> None:
        for attr in ("state_dim", "input_dim", "param_dim"):
            value = getattr(self, attr)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 0:
                raise TypeError(f"{attr} must be a non-negative int, got {value!r}")
        if self.state_dim == 0 or self.input_dim == 0:
            raise ValueError(
                f"state_dim and input_dim must be positive, got {self.state_dim}, {self.input_dim}"
            )
        lo = _as_float_tuple("u_low", self.u_low, self.input_dim)
        hi = _as_float_tuple("u_high", self.u_high, self.input_dim)
        if any(a > b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(f"u_low must be <= u_high elementwise, got u_low={lo}, u_high={hi}")
        if any(a == math.inf for a in lo) or any(b == -math.inf for b in hi):
            raise ValueError(
                "u_low may be -inf but not +inf, and u_high +inf but not -inf (no finite input would lie in "
                f"the box), got u_low={lo}, u_high={hi}"
            )
        object.__setattr__(self, "u_low", lo)
        object.__setattr__(self, "u_high", hi)
        for attr, dim, prefix in (
            ("state_names", self.state_dim, "x"),
            ("input_names", self.input_dim, "u"),
            ("param_names", self.param_dim, "p"),
        ):
            names = tuple(getattr(self, attr))
            if not names:
                names = tuple(f"{prefix}{i}" for i in range(dim))
            if len(names) != dim:
                raise ValueError(f"{attr} must have {dim} names, got {len(names)}: {names!r}")
            object.__setattr__(self, attr, names)
        if self.input_weights is not None:
            w = _as_float_tuple("input_weights", self.input_weights, self.input_dim)
            if not all(math.isfinite(v) and v > 0 for v in w):
                raise ValueError(f"input_weights must be finite and > 0, got {w}")
            object.__setattr__(self, "input_weights", w)
        if not callable(self.f) or not callable(self.g):
            raise TypeError("f and g must be callables (x, p) -> expressions")


def ecbf_gains_from_cascade(cascade: Sequence[float]) -> np.ndarray:
    """ECBF gain vector ``K = [c_0, …, c_{r-1}]`` equivalent to cascade coefficients ``k^1…k^r``.

    The cascade ``m⁰ = h, mʲ = ṁʲ⁻¹ + kʲ mʲ⁻¹`` (T eq. 4.34) expands to
    ``h⁽ʳ⁾ + c_{r-1} h⁽ʳ⁻¹⁾ + … + c_0 h`` where ``∏ (s + kʲ) = sʳ + c_{r-1} sʳ⁻¹ + … + c_0``.
    """
    poly = np.poly(-np.asarray(cascade, dtype=float))  # [1, c_{r-1}, ..., c_0]
    return np.real(poly[1:][::-1]).astype(float)


def _check_ecbf_poles(name: str, gains: tuple[float, ...]) -> None:
    # characteristic polynomial s^r + K_{r-1} s^{r-1} + ... + K_0
    coeffs = np.concatenate([[1.0], np.asarray(gains[::-1])])
    roots = np.roots(coeffs)
    scale = max(1.0, float(np.max(np.abs(roots)))) if roots.size else 1.0
    bad = [r for r in roots if abs(r.imag) > 1e-9 * scale or r.real >= 0.0]
    if bad:
        pretty = ", ".join(f"{r.real:.4g}{r.imag:+.4g}j" for r in roots)
        raise ValueError(
            f"barrier {name!r}: ECBF gain vector K={list(gains)} gives poles [{pretty}]; the ECBF "
            "condition needs real negative poles (T eq. 3.34; docs/shields.md). Use form='hocbf' with positive cascade "
            "coefficients k^j (poles -k^j), or choose K as the coefficients of prod(s + p_j), p_j > 0."
        )


@dataclass(frozen=True)
class Barrier:
    """A barrier function ``h(x, p)`` with its constraint form and class-K gains (T §3.3, eq. 3.34 and 4.34).

    Args:
        name: label used in ``info`` tables and warnings.
        h: callable ``(x, p) -> scalar expression``; the safe set is ``{x : h(x, p) ≥ 0}``.
        gains: meaning depends on ``form``:

            * ``"cbf"`` — one coefficient ``α`` of the linear class-K function, relative degree 1:
              ``L_f h + L_g h u + α h ≥ 0``;
            * ``"hocbf"`` — cascade coefficients ``k¹ … kʳ`` (T eq. 4.34), all ``> 0``; poles ``-kʲ``;
            * ``"ecbf"`` — gain vector ``K = [K_0 … K_{r-1}]`` acting on ``[h, ḣ, …, h⁽ʳ⁻¹⁾]``
              (T eq. 3.34, Q eq. 1); its poles must be real and negative (checked).

            * ``"sampled"`` — a sampled-data row, not a continuous-time condition: ``gains`` are the
              times ``0 < t_1 < … < t_N`` (s) within one zero-order hold at which the Taylor lower
              bound of ``h`` along the held input must be ``≥ 0``:
              ``h(t) ≥ Σ_{i<r} tⁱ/i! L_fⁱh + tʳ/r! (L_fʳh + L_g L_fʳ⁻¹h u) − tʳ⁺¹/(r+1)! M(x, p)``
              with ``M`` = ``remainder`` (a bound on ``|h⁽ʳ⁺¹⁾|`` along every trajectory of one hold
              from ``x``, every input of the box). All ``N`` bounds share the direction
              ``L_g L_fʳ⁻¹h``, so they are one row, ``A = −c L_g L_fʳ⁻¹h``,
              ``b = c min_j [L_fʳh + Σ_{i<r} r!/(i! t_jʳ⁻ⁱ) L_fⁱh − t_j M/(r+1)]`` with
              ``c = t_Nʳ/r!`` (the row in the units of ``h``): the row holding at ``x`` implies
              ``h ≥ 0`` at every ``t_j`` (Taylor's theorem with the Lagrange remainder).

        form: ``"cbf"``, ``"hocbf"``, ``"ecbf"`` or ``"sampled"``.
        relative_degree: expected relative degree; ``None`` finds it automatically. If given, it is
            checked against the derived one.
        units: unit of ``h`` (e.g. ``"m"`` or ``"m^2"``), for tables.
        priority: the barrier's tier in the shield's relaxation (an int, default 0; higher = kept
            first). Only used when the QP is infeasible: the least violation of the highest tier is
            found first, the next tier's with it fixed, and so on (:mod:`shields.qp`). Barriers of
            equal priority share one least-squares violation, as with a single tier.
        remainder: ``form="sampled"`` only: callable ``(x, p) -> expression``, the bound ``M ≥ 0`` on
            ``|h⁽ʳ⁺¹⁾|`` over one hold (units of ``h`` per sˡ, ``l = r + 1``); evaluated in the row,
            never differentiated. ``None``: ``M = 0`` (exact when ``h⁽ʳ⁺¹⁾ ≡ 0``, e.g. ``v̈ = J`` held).
    """

    name: str
    h: Callable[[Any, Any], Any]
    gains: Sequence[float]
    form: BarrierForm = "hocbf"
    relative_degree: int | None = None
    units: str = ""
    priority: int = 0
    remainder: Callable[[Any, Any], Any] | None = None
    _ecbf: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.form not in ("cbf", "hocbf", "ecbf", "sampled"):
            raise ValueError(
                f"barrier {self.name!r}: form must be 'cbf', 'hocbf', 'ecbf' or 'sampled', got {self.form!r}"
            )
        if self.remainder is not None and (self.form != "sampled" or not callable(self.remainder)):
            raise TypeError(
                f"barrier {self.name!r}: remainder must be None or a callable (x, p) -> expression, and "
                f"only with form='sampled'; got {self.remainder!r} with form={self.form!r}"
            )
        if isinstance(self.priority, bool) or not isinstance(self.priority, int | np.integer):
            raise TypeError(f"barrier {self.name!r}: priority must be an int, got {self.priority!r}")
        object.__setattr__(self, "priority", int(self.priority))
        if not callable(self.h):
            raise TypeError(f"barrier {self.name!r}: h must be a callable (x, p) -> expression")
        gains = _as_float_tuple(f"barrier {self.name!r} gains", self.gains)
        if not gains or not all(math.isfinite(k) for k in gains):
            raise ValueError(f"barrier {self.name!r}: gains must be finite and non-empty, got {gains}")
        object.__setattr__(self, "gains", gains)
        if self.form == "cbf" and len(gains) != 1:
            raise ValueError(
                f"barrier {self.name!r}: form='cbf' takes one gain alpha, got {len(gains)}: {gains}; "
                "use form='hocbf' or 'ecbf' for relative degree > 1"
            )
        if self.form == "sampled":
            if not all(k > 0 for k in gains) or any(b <= a for a, b in itertools.pairwise(gains)):
                raise ValueError(
                    f"barrier {self.name!r}: form='sampled' takes increasing sample times > 0 (s) as gains, "
                    f"got {list(gains)}"
                )
            object.__setattr__(self, "gains", gains)
            return
        if self.form in ("cbf", "hocbf"):
            if any(k <= 0 for k in gains):
                raise ValueError(
                    f"barrier {self.name!r}: class-K coefficients must be > 0, got {list(gains)}"
                )
            ecbf = tuple(float(c) for c in ecbf_gains_from_cascade(gains))
        else:
            _check_ecbf_poles(self.name, gains)
            ecbf = gains
        if self.relative_degree is not None and self.relative_degree != len(gains):
            raise ValueError(
                f"barrier {self.name!r}: {len(gains)} gains given but relative_degree="
                f"{self.relative_degree}; a barrier of relative degree r needs r gains"
            )
        object.__setattr__(self, "_ecbf", ecbf)

    @property
    def order(self) -> int | None:
        """Number of gains, i.e. the relative degree the gains are written for (``None`` for
        ``form="sampled"``, whose gains are sample times and fit any relative degree)."""
        return None if self.form == "sampled" else len(self.gains)

    @property
    def ecbf_gains(self) -> tuple[float, ...]:
        """Equivalent ECBF gain vector ``K`` (``b = L_fʳ h + K·ξ``, T eq. 4.40)."""
        return self._ecbf
