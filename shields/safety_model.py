"""Lie-derivative engine and CBF constraint rows for many barriers at once (T §3.3, §4.4, eq. 4.37–4.40).

:class:`SafetyModel` takes one :class:`~shields.model.ControlAffineModel` and a list of
:class:`~shields.model.Barrier` s, derives for every barrier ``h_i``

* the Lie derivatives ``L_f^j h_i`` (``j = 0 … r_i``) and the decoupling row ``L_g L_f^{r_i-1} h_i``
  by repeated symbolic differentiation of the one definition of ``f``, ``g``, ``h``;
* its relative degree ``r_i`` (the first ``j`` at which ``L_g L_f^{j-1} h_i`` does not vanish);
* the constraint row of T eq. 4.37–4.40: ``A_i = −L_g L_f^{r_i−1} h_i``,
  ``b_i = L_f^{r_i} h_i + K_i·[h_i, L_f h_i, …, L_f^{r_i−1} h_i]``, i.e. ``A u ≤ b``,

and compiles ``(x, p) ↦ (h, A, b)`` into one native function (:mod:`shields.codegen`), so building all
rows of a 16-barrier problem costs about a microsecond.

**Checked and unchecked paths.** :meth:`SafetyModel.constraints`, :meth:`~SafetyModel.barrier_values`,
:meth:`~SafetyModel.constraints_batch`, :meth:`~SafetyModel.dynamics` and
:meth:`~SafetyModel.lie_derivatives` check the shape and finiteness of ``x`` and ``p`` and raise a
``ValueError`` naming the argument. :meth:`~SafetyModel.evaluate`, the shields' hot path, checks only
the lengths (a wrong one raises ``ValueError``); the shield validates states before calling it.

**Concurrency.** A safety model holds no per-call state of its own and may be shared by any number of
threads (the env packages share one model per configuration through ``functools.lru_cache``): the
symbolic functions and the compiled code are read-only, and every buffer handed to C is per thread
(:class:`shields.codegen.NativeFunction`). Every thread gets exactly the results it would get alone.
The array :meth:`~SafetyModel.evaluate` returns is that thread's reused buffer; all other methods
return new arrays. Envs and shields are *not* thread-safe themselves (they hold the episode state):
use one instance per thread (or per process); separate instances in separate threads are safe.
Models pickle, cloudpickle and deepcopy; the copy compiles (from the cache) on arrival.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import threading
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from shields.codegen import NativeFunction
from shields.fastpath import split_rows
from shields.model import Barrier, ControlAffineModel
from shields.typing import FloatArray

__all__ = ["MAX_RELATIVE_DEGREE", "Constraints", "SafetyModel"]

_NO_PARAMS = np.zeros(0)
_DYN_LOCK = threading.Lock()

MAX_RELATIVE_DEGREE = 8


@dataclass(frozen=True)
class Constraints:
    """CBF constraints at one state: ``A u ≤ b`` plus the barrier values ``h`` (on that state).

    Attributes:
        h: barrier values, shape ``(n_barriers,)``.
        A: constraint matrix, shape ``(n_barriers, input_dim)``.
        b: right-hand side, shape ``(n_barriers,)``.
    """

    h: np.ndarray
    A: np.ndarray
    b: np.ndarray


class _PreparedCall:
    """One caller's native evaluation of a :class:`~shields.codegen.NativeFunction`: its own input,
    output and work buffers and ready ctypes arguments, so a call is one C call plus two buffer
    copies (≈ 0.6 µs instead of ≈ 1 µs). ``h``, ``A``, ``b`` are views of the output buffer (valid
    until the next call). Not thread-safe: :class:`SafetyModel` keeps one per thread."""

    __slots__ = ("A", "_args", "_call", "_fn", "_keep", "b", "h", "np", "nx", "out", "p", "x")

    def __init__(self, fn: NativeFunction, nb: int, m: int) -> None:
        self._fn = fn
        self.nx, self.np = fn.nx, fn.np
        bx, bp = np.zeros(max(fn.nx, 1)), np.zeros(max(fn.np, 1))
        out, w = np.zeros(max(fn.nout, 1)), np.zeros(fn.work_size)
        self.x, self.p, self.out = bx[: fn.nx], bp[: fn.np], out[: fn.nout]
        self.h, self.A, self.b = (
            out[:nb],
            out[nb : nb + nb * m].reshape(nb, m),
            out[nb + nb * m : nb + nb * m + nb],
        )
        self._keep = (bx, bp, out, w)
        self._call = None
        lib_fn = fn.c_function
        if lib_fn is not None:  # the same C function without argtypes, called with ready ctypes values
            address = ctypes.cast(lib_fn, ctypes.c_void_p).value
            self._call = type(lib_fn)(address)
            self._call.restype = ctypes.c_int
            self._args = (ctypes.c_longlong(1), *(ctypes.c_void_p(a.ctypes.data) for a in self._keep))

    def __call__(self, x: FloatArray, p: FloatArray) -> np.ndarray:
        """The packed output at ``(x, p)`` in :attr:`out` (lengths checked as ``NativeFunction``)."""
        if self._call is None:  # CasADi's interpreter (no C compiler)
            self.out[...] = self._fn(x, p)
            return self.out
        if len(x) != self.nx:
            raise ValueError(f"{self._fn.name}: x must have {self.nx} entries, got {len(x)}")
        self.x[...] = x
        if self.np:
            if len(p) != self.np:
                raise ValueError(f"{self._fn.name}: p must have {self.np} entries, got {len(p)}")
            self.p[...] = p
        self._call(*self._args)
        return self.out


def _to_sx_vector(value, length: int, what: str) -> ca.SX:
    if isinstance(value, list | tuple):
        expr = ca.vertcat(*[ca.SX(v) if not isinstance(v, ca.SX) else v for v in value])
    else:
        expr = ca.SX(value)
    if expr.numel() != length:
        raise ValueError(f"{what} must have {length} entries, got {expr.numel()}")
    return ca.reshape(expr, length, 1)


def _to_sx_matrix(value, rows: int, cols: int, what: str) -> ca.SX:
    if isinstance(value, list | tuple):
        expr = ca.vertcat(*[ca.horzcat(*[ca.SX(v) for v in row]) for row in value])
    else:
        expr = ca.SX(value)
    if expr.shape != (rows, cols):
        raise ValueError(f"{what} must have shape ({rows}, {cols}), got {expr.shape}")
    return expr


class SafetyModel:
    """What a shield may assume about an environment (docs/design.md): nominal model + barriers.

    Args:
        model: the nominal control-affine dynamics.
        barriers: the barriers, in the order of ``info["h"]``.
        name: identifier (C symbol prefix, cache key); letters, digits and ``_`` only.

    Attributes:
        relative_degrees: derived relative degree of each barrier.
        barrier_names: names in row order.
        priorities: each row's :attr:`Barrier.priority <shields.model.Barrier.priority>` (tier of the
            relaxation, higher = kept first), in row order.

    Example:
        >>> from shields import Barrier, ControlAffineModel, SafetyModel
        >>> m = ControlAffineModel("di", 2, 1, f=lambda x, p: [x[1], 0], g=lambda x, p: [[0], [1]],
        ...                        u_low=[-1], u_high=[1])
        >>> sm = SafetyModel(m, [Barrier("wall", lambda x, p: 1 - x[0], gains=[2, 3])], name="di")
        >>> sm.relative_degrees
        (2,)
        >>> c = sm.constraints([0.0, 0.5])
        >>> [round(float(v), 6) for v in (c.h[0], c.A[0, 0], c.b[0])]
        [1.0, 1.0, 3.5]
    """

    def __init__(self, model: ControlAffineModel, barriers: Sequence[Barrier], name: str) -> None:
        if not isinstance(model, ControlAffineModel):
            raise TypeError(f"model must be a ControlAffineModel, got {type(model).__name__}")
        barriers = tuple(barriers)
        if not barriers:
            raise ValueError("barriers must contain at least one Barrier")
        for b in barriers:
            if not isinstance(b, Barrier):
                raise TypeError(f"barriers must be Barrier instances, got {type(b).__name__}")
        if not name.replace("_", "").isalnum() or not name[0].isalpha():
            raise ValueError(f"name must be a C identifier (letters, digits, _), got {name!r}")
        # None after unpickling (the user's Python callables do not travel; see __getstate__)
        self.model: ControlAffineModel | None = model
        self.barriers: tuple[Barrier, ...] | None = barriers
        self.name = name
        self.barrier_names = tuple(b.name for b in barriers)
        self.priorities = tuple(b.priority for b in barriers)
        n, m, npar = model.state_dim, model.input_dim, model.param_dim
        self.state_dim, self.input_dim, self.param_dim = n, m, npar
        self.u_low = np.array(model.u_low, dtype=float)
        self.u_high = np.array(model.u_high, dtype=float)
        self.input_weights = None if model.input_weights is None else np.array(model.input_weights)

        x = ca.SX.sym("x", n)
        p = ca.SX.sym("p", npar)
        f = _to_sx_vector(_call(model.f, model, "f", x, p), n, f"model {model.name!r}: f(x, p)")
        g = _to_sx_matrix(_call(model.g, model, "g", x, p), n, m, f"model {model.name!r}: g(x, p)")
        self._x, self._p, self._f, self._g = x, p, f, g

        rng = np.random.default_rng(0)
        samples = [(rng.standard_normal(n), rng.standard_normal(npar)) for _ in range(8)]
        self._lie: list[list[ca.SX]] = []
        self._rows: list[ca.SX] = []
        degrees = []
        h_all, a_rows, b_all = [], [], []
        for bar in barriers:
            h = _call(bar.h, model, f"barrier {bar.name!r}: h", x, p)
            h = _to_sx_vector(h, 1, f"barrier {bar.name!r}: h(x, p)")
            lie = [h]
            row = None
            for _ in range(MAX_RELATIVE_DEGREE):
                grad = ca.jacobian(lie[-1], x)
                lg = grad @ g
                lf = grad @ f
                if _structurally_nonzero(lg):
                    row = lg
                    lie.append(lf)
                    break
                lie.append(lf)
            if row is None:
                raise ValueError(
                    f"barrier {bar.name!r}: no input appears in its first {MAX_RELATIVE_DEGREE} time "
                    "derivatives; it has no relative degree w.r.t. this model and cannot be enforced"
                )
            r = len(lie) - 1
            if bar.relative_degree is not None and bar.relative_degree != r:
                raise ValueError(
                    f"barrier {bar.name!r}: declared relative_degree={bar.relative_degree} but the "
                    f"input first appears in derivative {r}"
                )
            if bar.order is not None and bar.order != r:
                raise ValueError(
                    f"barrier {bar.name!r} has relative degree {r} w.r.t. model {model.name!r} but "
                    f"{bar.order} gains were given ({list(bar.gains)}); give {r} gains"
                )
            row_fn = ca.Function("row", [x, p], [row])
            if all(np.allclose(np.asarray(row_fn(xs, ps)), 0.0) for xs, ps in samples):
                warnings.warn(
                    f"barrier {bar.name!r}: its decoupling row L_g L_f^{r - 1} h vanished at every "
                    "sampled state; the constraint may not see the input",
                    RuntimeWarning,
                    stacklevel=2,
                )
            degrees.append(r)
            self._lie.append(lie)
            self._rows.append(row)
            h_all.append(h)
            if bar.form == "sampled":  # scaled by t_N^r / r!: the row in h's units (the Taylor bound at t_N)
                scale = bar.gains[-1] ** r / math.factorial(r)
                a_rows.append(-scale * row)
                b_all.append(scale * _sampled_rhs(bar, lie, r, model, x, p))
            else:
                a_rows.append(-row)
                b_all.append(_rhs(bar, lie, r))
        self.relative_degrees = tuple(degrees)
        self.n_barriers = len(barriers)
        A = ca.vertcat(*a_rows)
        out = ca.densify(ca.vertcat(ca.vertcat(*h_all), ca.reshape(A.T, -1, 1), ca.vertcat(*b_all)))
        tag = hashlib.sha1(str(out).encode()).hexdigest()[:8]
        self._cbf_casadi = ca.Function(f"{name}_cbf", [x, p], [out])
        self._fn_name = f"{name}_cbf_{tag}"
        self._fn = NativeFunction(self._cbf_casadi, self._fn_name)
        self._h_fn: NativeFunction | None = None  # h alone, compiled on first use (barrier_values_batch)
        dyn = ca.densify(ca.vertcat(f, ca.reshape(g.T, -1, 1)))
        self._dyn_casadi = ca.Function(f"{name}_dyn", [x, p], [dyn])
        self._dyn_name = f"{name}_dyn_{hashlib.sha1(str(dyn).encode()).hexdigest()[:8]}"
        self._dyn_fn: NativeFunction | None = None
        self._lie_casadi = [
            ca.Function("lie", [x, p], [ca.vertcat(*lie), row.T])
            for lie, row in zip(self._lie, self._rows, strict=True)
        ]
        self._nb = self.n_barriers
        self._local = threading.local()  # this thread's _PreparedCall (SafetyModel.evaluate)

    def lie_expressions(self) -> tuple[ca.SX, ca.SX, list[list[ca.SX]]] | None:
        """The symbolic state ``x``, parameters ``p`` and each barrier's Lie derivatives
        ``[h_i, L_f h_i, …, L_f^{r_i − 1} h_i]`` (CasADi ``SX``), for code that differentiates them
        further (:func:`shields.learning.mvgp.lie_gradients`); ``None`` on an unpickled model, which
        carries no symbolic expressions."""
        lie = self.__dict__.get("_lie")
        if lie is None:
            return None
        return self._x, self._p, lie

    # ------------------------------------------------------------------ pickling
    # CasADi functions serialise; ctypes handles and the user's Python callables (often lambdas) do
    # not. An unpickled model (e.g. sent from an AsyncVectorEnv worker) evaluates, differentiates and
    # compiles exactly like the original; only `model.f/g` and `barriers[i].h` are not carried.
    _UNPICKLED = (
        "_fn",
        "_dyn_fn",
        "_h_fn",
        "_x",
        "_p",
        "_f",
        "_g",
        "_lie",
        "_rows",
        "model",
        "barriers",
        "_local",
    )

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._UNPICKLED}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.__dict__.setdefault("priorities", (0,) * self.n_barriers)  # pickled before priorities
        self.model = None
        self.barriers = None
        self._dyn_fn = None
        self._h_fn = None
        self._fn = NativeFunction(self._cbf_casadi, self._fn_name)
        self._local = threading.local()

    # ------------------------------------------------------------------ evaluation
    @property
    def codegen(self) -> str:
        """The code-generation mode of the rows: ``"native"`` (compiled C) or ``"casadi"`` (interpreter
        fallback; :mod:`shields.codegen`)."""
        return self._fn.codegen

    @property
    def backend(self) -> str:
        """Deprecated alias of :attr:`codegen` (``backend`` names the QP solver elsewhere)."""
        warnings.warn(
            "SafetyModel.backend is deprecated; use SafetyModel.codegen", DeprecationWarning, stacklevel=2
        )
        return self.codegen

    def _check_x_p(self, x: object, p: object) -> tuple[np.ndarray, np.ndarray]:
        x = _finite(x, "x", (self.state_dim,), self.name)
        if self.param_dim:
            if p is None:
                raise ValueError(f"safety model {self.name!r} needs {self.param_dim} parameters p")
            p = _finite(p, "p", (self.param_dim,), self.name)
        else:
            p = np.zeros(0)
        return x, p

    def _prepared(self) -> _PreparedCall:
        try:
            return self._local.call
        except AttributeError:
            call = self._local.call = _PreparedCall(self._fn, self._nb, self.input_dim)
            return call

    def evaluate(self, x: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """Raw packed output ``[h (nb), A row-major (nb·m), b (nb)]`` in this thread's reused buffer.

        The fast path used by the shields: only the lengths of ``x`` (``state_dim``) and ``p``
        (``param_dim``) are checked, not their values (NaN in, NaN out). Copy the result if you keep
        it past this thread's next call; other threads never write to it.
        """
        return self._prepared()(x, _NO_PARAMS if p is None else p)

    def evaluate_rows(
        self, x: FloatArray, p: FloatArray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` as ``(h (nb,), A (nb, m), b (nb,))``: views of this thread's reused
        buffer (overwritten by its next :meth:`evaluate`); ``x``, ``p`` arrays or sequences of floats."""
        call = self._prepared()
        call(x, _NO_PARAMS if p is None else p)
        return call.h, call.A, call.b

    def constraints(self, x, p=None) -> Constraints:
        """Barrier values and the rows ``A u ≤ b`` at state ``x`` with parameters ``p`` (new arrays)."""
        x, p = self._check_x_p(x, p)
        out = self._fn(x, p)
        nb, m = self._nb, self.input_dim
        return Constraints(
            h=out[:nb].copy(),
            A=out[nb : nb + nb * m].reshape(nb, m).copy(),
            b=out[nb + nb * m :].copy(),
        )

    def barrier_values(self, x, p=None) -> np.ndarray:
        """``h_i(x, p)`` for every barrier (new array)."""
        x, p = self._check_x_p(x, p)
        return self._fn(x, p)[: self._nb].copy()

    def barrier_values_batch(self, X: np.ndarray, P: np.ndarray | None = None) -> np.ndarray:
        """``h_i`` at ``N`` states at once, ``(N, nb)`` (the ``h`` of :meth:`constraints_batch`, the same
        expressions, without the Lie derivatives and rows: a separate compiled function, built on first
        use; an order of magnitude cheaper for barriers of relative degree 2–3). Checks as
        :meth:`constraints_batch`."""
        X, P = self._check_batch(X, P)
        if self._h_fn is None:
            x = ca.SX.sym("x", self.state_dim)
            p = ca.SX.sym("p", self.param_dim)
            h = self._cbf_casadi(x, p)[: self._nb]
            self._h_fn = NativeFunction(ca.Function(f"{self.name}_h", [x, p], [h]), f"{self._fn_name}_h")
        return self._h_fn.batch(X, P)

    def _check_batch(self, X: np.ndarray, P: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``(X, P)`` checked for :meth:`constraints_batch` (``P`` an ``(N, 0)`` array without parameters)."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.state_dim:
            raise ValueError(f"states X must have shape (N, {self.state_dim}), got {X.shape}")
        X = _finite(X, "X", X.shape, self.name)
        if self.param_dim:
            if P is None:
                raise ValueError(
                    f"safety model {self.name!r} needs parameters P of shape (N, {self.param_dim})"
                )
            return X, _finite(P, "P", (X.shape[0], self.param_dim), self.name)
        return X, np.zeros((X.shape[0], 0))

    def constraints_batch(self, X: np.ndarray, P: np.ndarray | None = None) -> Constraints:
        """Constraints at ``N`` states at once: ``h (N, nb)``, ``A (N, nb, m)``, ``b (N, nb)``."""
        X, P = self._check_batch(X, P)
        out = self._fn.batch(X, P)
        nb, m = self._nb, self.input_dim
        h, A, b = split_rows(out, nb, nb * m)  # contiguous blocks with numba (shields.fastpath)
        return Constraints(h=h, A=A.reshape(-1, nb, m), b=b)

    def dynamics(self, x, p=None) -> tuple[np.ndarray, np.ndarray]:
        """The nominal ``f(x, p)`` (shape ``(n,)``) and ``g(x, p)`` (shape ``(n, m)``), new arrays."""
        x, p = self._check_x_p(x, p)
        if self._dyn_fn is None:
            with _DYN_LOCK:  # threads sharing the model build it once
                if self._dyn_fn is None:
                    self._dyn_fn = NativeFunction(self._dyn_casadi, self._dyn_name)
        out = self._dyn_fn(x, p)
        n, m = self.state_dim, self.input_dim
        return out[:n].copy(), out[n:].reshape(n, m).copy()

    def dynamics_batch(self, X: np.ndarray, P: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`dynamics` at ``N`` states at once (one native call): ``f (N, n)`` and ``g (N, n, m)``.

        ``X`` is ``(N, n)``, ``P`` ``(N, param_dim)`` when the model has parameters; both must be finite
        (``ValueError`` naming the argument otherwise)."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.state_dim:
            raise ValueError(f"states X must have shape (N, {self.state_dim}), got {X.shape}")
        X = _finite(X, "X", X.shape, self.name)
        if self.param_dim:
            if P is None:
                raise ValueError(
                    f"safety model {self.name!r} needs parameters P of shape (N, {self.param_dim})"
                )
            P = _finite(P, "P", (X.shape[0], self.param_dim), self.name)
        if self._dyn_fn is None:
            with _DYN_LOCK:
                if self._dyn_fn is None:
                    self._dyn_fn = NativeFunction(self._dyn_casadi, self._dyn_name)
        out = self._dyn_fn.batch(X, P if P is not None and self.param_dim else np.zeros((X.shape[0], 0)))
        n, m = self.state_dim, self.input_dim
        return out[:, :n], out[:, n:].reshape(-1, n, m)

    def lie_derivatives(self, index: int, x, p=None) -> tuple[np.ndarray, np.ndarray]:
        """For barrier ``index``: ``[h, L_f h, …, L_f^r h]`` and the decoupling row ``L_g L_f^{r-1} h``.

        Evaluated with CasADi's interpreter (for tests and diagnostics, not the hot path).
        """
        x, p = self._check_x_p(x, p)
        a, b = self._lie_casadi[index](x, p)
        return np.asarray(a).reshape(-1), np.asarray(b).reshape(-1)

    def __repr__(self) -> str:
        bars = ", ".join(
            f"{n}(r={r})" for n, r in zip(self.barrier_names, self.relative_degrees, strict=True)
        )
        return f"SafetyModel({self.name!r}, n={self.state_dim}, m={self.input_dim}, barriers=[{bars}])"


def _rhs(bar: Barrier, lie: list[ca.SX], r: int) -> ca.SX:
    """``b = L_fʳ h + K·[h, …, L_fʳ⁻¹ h]`` of a continuous-time barrier (T eq. 4.40)."""
    K = bar.ecbf_gains
    return lie[r] + sum(K[j] * lie[j] for j in range(r))


def _sampled_rhs(
    bar: Barrier, lie: list[ca.SX], r: int, model: ControlAffineModel, x: ca.SX, p: ca.SX
) -> ca.SX:
    """``b`` of a ``form="sampled"`` barrier (:class:`~shields.model.Barrier`): the tightest of the
    Taylor rows ``L_fʳh + Σ_{i<r} r!/(i! tʳ⁻ⁱ) L_fⁱh − t M/(r+1)`` over the sample times ``t``."""
    if bar.remainder is None:
        M: ca.SX | float = 0.0
    else:
        M = _to_sx_vector(_call(bar.remainder, model, f"barrier {bar.name!r}: remainder", x, p), 1, "M")
    rows = []
    for t in bar.gains:
        xi = sum(math.factorial(r) / (math.factorial(i) * t ** (r - i)) * lie[i] for i in range(r))
        rows.append(lie[r] + xi - t * M / (r + 1))
    b = rows[0]
    for row in rows[1:]:
        b = ca.fmin(b, row)
    return b


def _structurally_nonzero(expr: ca.SX) -> bool:
    """True if any entry of ``expr`` is not a structural (symbolic) zero."""
    expr = ca.simplify(expr)
    return any(not expr[i].is_zero() for i in range(expr.numel()))


def _finite(value: object, what: str, shape: tuple[int, ...], model: str) -> np.ndarray:
    """``value`` as a float array of ``shape`` with finite entries, else a ``ValueError`` naming it."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"safety model {model!r}: {what} must be real numbers, got {value!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"safety model {model!r}: {what} must have shape {shape}, got {arr.shape}")
    # a state vector: math.isfinite per entry is ~5x cheaper than the ufunc and its reduction
    # a batch: one sum first (NaN and ±inf propagate), the element-wise test only if it is not finite
    if not (
        all(map(math.isfinite, arr.tolist()))
        if arr.ndim == 1
        else (math.isfinite(arr.sum()) or np.isfinite(arr).all())
    ):
        raise ValueError(f"safety model {model!r}: {what} must be finite, got {value!r}")
    return arr


def _call(fn, model: ControlAffineModel, what: str, x: ca.SX, p: ca.SX):
    """``fn(x, p)``; an index past ``x`` or ``p`` becomes a ``ValueError`` naming the dimension."""
    try:
        return fn(x, p)
    except (RuntimeError, IndexError) as exc:
        error = exc
    n, npar = model.state_dim, model.param_dim
    for dim, name, wide_x, wide_p in (
        ("param_dim", "p", x, ca.SX.sym("p", npar + 64)),
        ("state_dim", "x", ca.SX.sym("x", n + 64), p),
    ):
        try:
            fn(wide_x, wide_p)
        except (RuntimeError, IndexError):
            continue
        size = npar if name == "p" else n
        raise ValueError(
            f"model {model.name!r}: {what}(x, p) indexes {name} beyond its {size} entries "
            f"({dim}={size}); give {dim} = the length of {name} it uses"
        ) from error
    raise ValueError(f"model {model.name!r}: {what}(x, p) failed on symbolic inputs: {error}") from error
