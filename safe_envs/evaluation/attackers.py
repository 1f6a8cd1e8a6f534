"""Attackers that search *through* the shield: policies that plan against the barriers.

The stress policies of :mod:`safe_envs.evaluation.policies` do not look ahead; an optimising policy (an
RL agent trained under the shield) does, and finds any gap the shield's guarantee leaves between
samples, in its model or in its margins. These two attackers search for such gaps with the shield's
own means: each candidate request is filtered by a side-effect-free preview of the env's shield
(:meth:`shields.core.ShieldCore.preview_batch`: the same rows, margin, row hook and QP as the step
that follows, nothing recorded), the next state is predicted over one control period with the safety
model's own dynamics, the filtered input held (zero-order hold, :func:`shields.integrate.rk4` with
``substeps`` RK4 sub-steps per period), and the candidates are scored by the most critical
**normalised barrier** of the shield's safety model at the predicted states,
``J(x) = min_{i ∈ T} h_i(x, p) / s_i``, with ``T`` the targeted barriers (``barriers``: names or
``fnmatch`` patterns; by default those of the lowest relaxation tier, :attr:`shields.Barrier.priority`:
the rows the shield gives up first when its QP is infeasible, and every barrier of a model with one
tier — the tractor-trailer's obstacles, not its speed, steering and hitch limits, which the shield ranks
above them) and ``s_i`` a per-barrier scale: ``|h_i(x_0, p_0)|`` at the episode's first state
(floored at ``1e-6`` barrier units), or ``scales`` given. The initial value makes every barrier start
at ``J = 1`` and reads as "the fraction of the initial distance to the boundary left"; it needs no
knowledge of the barrier's range.
A barrier no candidate can decrease this step (by more than ``1e-6``, normalised: a steering angle the
shield holds at its stop, a speed held at 0) is left out of ``J`` for that step
(:meth:`ShieldLookahead.rank`): it would make every candidate tie at ``J = 0`` and hide the barriers
still open to attack. The attacker then sends the **raw request** of the best candidate (the shield
filters it). Parameters ``p`` are held over the prediction, as the shield's model holds them.

=========== ===============================================================================================
``search``  each step ``candidates`` requests (K = 16): the box vertices (all ``2^m`` when ``2^m ≤ K``, else
            K seeded random vertices), then seeded uniform samples of the box; each held for
            ``lookahead`` periods (H = 1: one hold), re-filtered by the preview at every predicted state;
            score the minimum of ``J`` over the H predicted states. Cost per step: ``K·H`` previews and
            predictions, batched (one native call each for the rows, the QPs and each RK4 stage).
``cem``     the cross-entropy method over request sequences (MPC style): a Gaussian over ``horizon``
            (H = 6) requests per input, ``population`` (N = 32) sequences per iteration clipped to the
            box, ``iterations`` (3) refits to the ``elites`` (E = 4) of lowest cost, cost = the minimum of
            ``J`` over the rolled-out horizon (each request filtered by the preview at its predicted
            state); sends the first request of the best sequence found, then replans from the next state
            with the mean shifted by one period. Cost per step: ``iterations·N·H`` previews and
            predictions, batched over the population.
=========== ===============================================================================================

Both are deterministic given ``reset(seed)`` (their own generator), work on any env whose shield is a
:class:`shields.CBFShield` in the wrapper stack they are given, or a subclass that changes only its row
hook (``adjust_constraints``, e.g. ``RobustCBFShield``; :func:`find_shield` walks ``gym.Wrapper.env``,
reads the shield's public ``core`` and refuses a shield that overrides ``filter_action``, whose preview
would not be what it applies), and need the control period ``dt`` (``env.unwrapped.dt``, or ``dt=``).
Without a shield they raise ``ValueError``: they search through the shield, and an unshielded run would
score candidates the env never sees filtered. Where the core has a row hook, the preview calls it per
candidate state, as the shield's single-env step does. A state estimate the shield cannot read (NaN,
missing) gets the first candidate (the shield applies its fallback whatever is sent).

Measured planning cost per step (CPU time; ``python -m scripts.attack_findings`` prints it with the
machine's load; ``docs/howto/evaluate_any_policy.md``): ``search`` 0.9 ms on ACC-v2 and 1.3 ms on
TractorTrailerClutter-v2, ``cem`` 8 ms and 17 ms.

Example:
    >>> from safe_envs.evaluation import make_run_env, run_episode
    >>> env = make_run_env("safe_envs/ACC-v2", shield=True, env_kwargs={"duration_s": 2.0})
    >>> run_episode(env, "search", seed=100000).stats["violated"]
    False
"""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_envs.typing import ArrayLike, FloatArray
from shields import CBFShield
from shields.core import InvalidStateError, ShieldCore
from shields.integrate import rk4

__all__ = ["CEMAttacker", "SearchAttacker", "ShieldLookahead", "find_shield"]

_SCALE_FLOOR = 1e-6  # barrier units: the smallest scale s_i (a barrier starting at its boundary)
_TIE = 1e-6  # normalised: a barrier no candidate decreases by more than this is left out of J


def find_shield(env: Any) -> ShieldCore:
    """The :class:`~shields.core.ShieldCore` of the first :class:`shields.CBFShield` in ``env``'s wrapper
    stack (``env`` itself, then each ``gym.Wrapper``'s ``env``), read through the shield's public ``core``.

    A shield that overrides :meth:`~shields.CBFShield.filter_action` (the GP shield's cone program, the
    mitigated shield's request-dependent rows) is refused: the core's preview would not be what it
    applies. Shields that change only the row hook (``adjust_constraints``) are previewed with it.

    Raises:
        ValueError: no shield in the stack (naming the layers seen), or one that filters in its own way.
    """
    layer, seen = env, []
    while layer is not None:
        if isinstance(layer, CBFShield):
            if type(layer).filter_action is not CBFShield.filter_action:
                raise ValueError(
                    f"{type(layer).__name__} filters in its own way (it overrides filter_action: a cone "
                    "program, rows that depend on the request), so a preview of its ShieldCore's QP would "
                    "not be what it applies; the attackers preview CBFShield and the shields that only "
                    "change its row hook (adjust_constraints). Pass shield=<a ShieldCore> to attack that "
                    "QP anyway"
                )
            return layer.core
        seen.append(type(layer).__name__)
        layer = layer.env if isinstance(layer, gym.Wrapper) else None
    raise ValueError(
        f"the attackers search through the shield, but the env has none (no shields.CBFShield among the "
        f"wrappers {seen}): shield it, e.g. make_run_env(env_id, shield=True) or CBFShield(env), or pass "
        "shield=<a ShieldCore>"
    )


def _control_period(env: Any, dt: float | None) -> float:
    if dt is None:
        dt = getattr(getattr(env, "unwrapped", None), "dt", None)
        if dt is None:
            raise ValueError(
                "the attackers predict one control period ahead and need its length: the env has no "
                "`dt` attribute (env.unwrapped.dt, s); pass dt=..."
            )
    value = float(dt)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"dt must be a finite number of seconds > 0, got {dt!r}")
    return value


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    return int(value)


class ShieldLookahead:
    """What both attackers share: the shield's preview, the one-period prediction and the score ``J``.

    Args:
        core: the env's shield (:func:`find_shield`).
        dt: control period, s (each filtered input is held that long).
        substeps: RK4 sub-steps per period of the prediction.
        barriers: the targeted barriers: names or ``fnmatch`` patterns of the shield's safety model
            (``"*"``: all); an entry that matches none raises ``ValueError`` listing the names. ``None``:
            the barriers of the lowest relaxation tier (:attr:`shields.Barrier.priority`), all of them
            when the model has one tier.
        scales: per-barrier scales ``s_i`` (barrier units, one per barrier of the model, > 0); ``None``:
            ``|h_i|`` at the episode's first state, floored at 1e-6.
    """

    def __init__(
        self,
        core: ShieldCore,
        dt: float,
        substeps: int = 4,
        barriers: Sequence[str] | None = None,
        scales: Any = None,
    ) -> None:
        if not isinstance(core, ShieldCore):
            raise TypeError(f"shield must be a shields.core.ShieldCore, got {type(core).__name__}")
        self.core = core
        self.model = core.safety_model
        self.dt = float(dt)
        self.substeps = _positive_int("substeps", substeps)
        names = self.model.barrier_names
        if barriers is None:  # the lowest relaxation tier: what the shield gives up first
            tiers = np.asarray(self.model.priorities)
            self.targets = np.flatnonzero(tiers == tiers.min())
        else:
            if isinstance(barriers, str):
                barriers = (barriers,)
            missing = [b for b in barriers if not fnmatch.filter(names, b)]
            if missing:
                raise ValueError(
                    f"barriers {missing} match no barrier of the shield's model; it has {list(names)}"
                )
            self.targets = np.array(
                [i for i, n in enumerate(names) if any(fnmatch.fnmatch(n, b) for b in barriers)]
            )
        self.fixed_scales: np.ndarray | None = None
        if scales is not None:
            s = np.asarray(scales, dtype=float).reshape(-1)
            if s.shape != (len(names),) or not np.all(np.isfinite(s) & (s > 0)):
                raise ValueError(
                    f"scales must be {len(names)} finite numbers > 0 (one per barrier {list(names)}), "
                    f"got {scales!r}"
                )
            self.fixed_scales = s
        self.scales: np.ndarray | None = self.fixed_scales
        self.lo = core.qp.u_low
        self.hi = core.qp.u_high

    def start(self, x: np.ndarray, p: FloatArray | None) -> None:
        """Fix the scales at the episode's first state (unless given)."""
        if self.fixed_scales is None:
            h = self.model.constraints(x, p if self.model.param_dim else None).h
            self.scales = np.maximum(np.abs(h), _SCALE_FLOOR)

    def tile(self, x: np.ndarray, p: FloatArray | None, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """``n`` copies of the state and parameters, as batch arrays."""
        X = np.repeat(np.asarray(x, dtype=float)[None], n, axis=0)
        P = np.repeat(np.asarray(p, dtype=float)[None], n, axis=0) if self.model.param_dim else None
        return X, P

    def filtered(self, U: np.ndarray, X: np.ndarray, P: np.ndarray | None) -> np.ndarray:
        """What the shield would apply to the requests ``U (N, m)`` at the states ``X`` (no side effect)."""
        core = self.core
        if core.adjust_rows is None:
            return core.preview_batch(U, X, P)[0].astype(float)
        return np.array(
            [core.preview(U[i], X[i], None if P is None else P[i])[0] for i in range(len(U))], dtype=float
        )

    def predict(self, X: np.ndarray, P: np.ndarray | None, U: np.ndarray) -> np.ndarray:
        """The states one period later under the held inputs ``U`` (the safety model's dynamics, RK4)."""
        model = self.model

        def rhs(t: Any, Z: np.ndarray) -> np.ndarray:
            F, G = model.dynamics_batch(Z, P)
            return F + np.einsum("nij,nj->ni", G, U)

        return rk4(rhs, X, self.dt, self.substeps)

    def values(self, X: np.ndarray, P: np.ndarray | None) -> np.ndarray:
        """The targeted ``h_i / s_i`` at each state of ``X (N, n)``: ``(N, |T|)``, ``+inf`` where the
        prediction left the finite numbers (such a candidate is never chosen)."""
        assert self.scales is not None, "call start() first"
        ok = np.isfinite(X).all(axis=1)
        out = np.full((len(X), self.targets.size), np.inf)
        if ok.any():
            h = self.model.constraints_batch(X[ok], None if P is None else P[ok]).h
            out[ok] = h[:, self.targets] / self.scales[self.targets]
        return out

    def rollout(self, S: np.ndarray, x: np.ndarray, p: FloatArray | None) -> np.ndarray:
        """The outcome of each request sequence ``S (N, H, m)`` from ``(x, p)``: per targeted barrier, the
        minimum of ``h_i / s_i`` over the ``H`` predicted states, ``(N, |T|)``; each request is filtered
        by the preview at the state it is applied in."""
        n, horizon = S.shape[:2]
        X, P = self.tile(x, p, n)
        low = np.full((n, self.targets.size), np.inf)
        alive = np.ones(n, dtype=bool)
        for t in range(horizon):
            idx = np.flatnonzero(alive)
            Pi = None if P is None else P[idx]
            U = self.filtered(S[idx, t], X[idx], Pi)
            Xn = self.predict(X[idx], Pi, U)
            X[idx] = Xn
            low[idx] = np.minimum(low[idx], self.values(Xn, Pi))
            alive &= np.isfinite(X).all(axis=1)
            if not alive.any():
                break
        return low

    def rank(self, low: np.ndarray, x: np.ndarray, p: FloatArray | None) -> np.ndarray:
        """The candidates ordered best (for the attacker) first by ``J``: the most critical normalised
        barrier among those some candidate can still decrease from its value at ``(x, p)`` (by more than
        ``1e-6``, normalised). A barrier the shield holds at its boundary (a steering angle at its stop,
        a speed at 0: ``h = 0`` whatever is requested) would otherwise make every candidate tie at ``J = 0``
        and hide the barriers still open to attack; all count when none can be decreased. Ties keep the
        candidates' order. ``low``: :meth:`rollout`'s ``(N, |T|)``."""
        now = self.values(*self.tile(x, p, 1))[0]
        open_ = np.min(low, axis=0) < now - _TIE
        J = np.min(low[:, open_] if open_.any() else low, axis=1)
        return np.argsort(J, kind="stable")


def _box(action_space: spaces.Space, name: str) -> spaces.Box:
    if not isinstance(action_space, spaces.Box):
        raise TypeError(f"policy {name!r} needs a gymnasium.spaces.Box action space, got {action_space!r}")
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"policy {name!r} needs finite action bounds, got low={action_space.low}, "
            f"high={action_space.high}"
        )
    return action_space


class _Attacker:
    """Common set-up: the box, the shield, the lookahead and the generator."""

    name = "attacker"

    def __init__(
        self,
        action_space: spaces.Space,
        env: Any,
        shield: ShieldCore | None,
        dt: float | None,
        substeps: int,
        barriers: Sequence[str] | None,
        scales: Any,
    ) -> None:
        self.space = _box(action_space, self.name)
        if shield is None:
            if env is None:
                raise ValueError(
                    f"policy {self.name!r} searches through the shield and needs the env it runs on "
                    "(env=..., a stack with a CBFShield) or shield=<a ShieldCore> and dt=..."
                )
            shield = find_shield(env)
        self.look = ShieldLookahead(shield, _control_period(env, dt), substeps, barriers, scales)
        # the candidates live in the shield's box (the action space ∩ the model's bounds)
        self.lo = np.maximum(self.look.lo, self.space.low.astype(float))
        self.hi = np.minimum(self.look.hi, self.space.high.astype(float))
        self.rng = np.random.default_rng()
        self._started = False

    def reset(self, seed: int | None = None) -> None:
        """Reseed the generator and forget the episode (scales, plans): equal seeds, equal actions."""
        self.rng = np.random.default_rng(seed)
        self.look.scales = self.look.fixed_scales
        self._started = False

    def _state(self, info: dict[str, Any]) -> tuple[np.ndarray, Any] | None:
        try:
            x, p = self.look.core.read_state(info)
        except InvalidStateError:
            return None
        if not self._started:
            self.look.start(x, p)
            self._started = True
        return x, p

    def _out(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u, dtype=self.space.dtype)


class SearchAttacker(_Attacker):
    """``search``: the best of ``candidates`` requests, each held ``lookahead`` periods (module table).

    Args:
        action_space: the env's action ``Box`` (finite).
        env: the env it runs on (its wrapper stack holds the shield; ``env.unwrapped.dt``).
        shield: the shield's core instead of ``env`` (then ``dt`` is needed).
        dt: the control period, s (default ``env.unwrapped.dt``).
        candidates: K requests per step (≥ 1).
        lookahead: H periods each candidate is held (≥ 1).
        substeps: RK4 sub-steps per period of the prediction.
        barriers, scales: the targeted barriers and their scales (:class:`ShieldLookahead`).
    """

    name = "search"

    def __init__(
        self,
        action_space: spaces.Space,
        env: Any = None,
        *,
        shield: ShieldCore | None = None,
        dt: float | None = None,
        candidates: int = 16,
        lookahead: int = 1,
        substeps: int = 4,
        barriers: Sequence[str] | None = None,
        scales: Any = None,
    ) -> None:
        super().__init__(action_space, env, shield, dt, substeps, barriers, scales)
        self.candidates = _positive_int("candidates", candidates)
        self.lookahead = _positive_int("lookahead", lookahead)
        m = self.lo.size
        corners = np.array(np.meshgrid(*[[0, 1]] * m, indexing="ij")).reshape(m, -1).T.astype(bool)
        self.vertices = np.where(corners, self.hi, self.lo)

    def candidate_requests(self) -> np.ndarray:
        """This step's ``(K, m)`` requests: the vertices (or K random ones), then uniform samples."""
        K, V = self.candidates, self.vertices
        if len(V) >= K:
            return V[self.rng.choice(len(V), K, replace=False)] if len(V) > K else V.copy()
        samples = self.rng.uniform(self.lo, self.hi, (K - len(V), self.lo.size))
        return np.concatenate([V, samples])

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        C = self.candidate_requests()
        state = self._state(info)
        if state is None:
            return self._out(C[0])
        x, p = state
        S = np.repeat(C[:, None, :], self.lookahead, axis=1)
        return self._out(C[int(self.look.rank(self.look.rollout(S, x, p), x, p)[0])])


class CEMAttacker(_Attacker):
    """``cem``: the cross-entropy method over request sequences, replanned every step (module table).

    Args:
        action_space, env, shield, dt, substeps, barriers, scales: as :class:`SearchAttacker`.
        horizon: H periods of each sequence.
        population: N sequences per iteration.
        elites: E sequences the Gaussian is refitted to (1 ≤ E ≤ N).
        iterations: refits per step.
        init_std: the Gaussian's initial standard deviation as a fraction of the box width.
    """

    name = "cem"

    def __init__(
        self,
        action_space: spaces.Space,
        env: Any = None,
        *,
        shield: ShieldCore | None = None,
        dt: float | None = None,
        horizon: int = 6,
        population: int = 32,
        elites: int = 4,
        iterations: int = 3,
        init_std: float = 0.5,
        substeps: int = 1,
        barriers: Sequence[str] | None = None,
        scales: Any = None,
    ) -> None:
        super().__init__(action_space, env, shield, dt, substeps, barriers, scales)
        self.horizon = _positive_int("horizon", horizon)
        self.population = _positive_int("population", population)
        self.elites = _positive_int("elites", elites)
        self.iterations = _positive_int("iterations", iterations)
        if self.elites > self.population:
            raise ValueError(f"elites must be <= population ({self.population}), got {elites!r}")
        if not (np.isfinite(init_std) and init_std > 0):
            raise ValueError(
                f"init_std must be a finite number > 0 (fraction of the box width), got {init_std!r}"
            )
        self.init_std = float(init_std)
        self._mean: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        """Reseed and forget the plan."""
        super().reset(seed)
        self._mean = None

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        H, N, E = self.horizon, self.population, self.elites
        lo, hi = self.lo, self.hi
        mean = self._mean if self._mean is not None else np.broadcast_to(0.5 * (lo + hi), (H, lo.size)).copy()
        std = np.broadcast_to(self.init_std * (hi - lo), mean.shape).copy()
        state = self._state(info)
        if state is None:
            self._mean = None
            return self._out(np.clip(mean[0], lo, hi))
        x, p = state
        best = mean
        for _ in range(self.iterations):
            S = np.clip(mean + std * self.rng.standard_normal((N, H, lo.size)), lo, hi)
            S[0] = best  # the best so far (first: the shifted plan) competes again, and wins ties
            order = self.look.rank(self.look.rollout(S, x, p), x, p)
            best = S[order[0]].copy()
            elite = S[order[:E]]
            mean, std = elite.mean(axis=0), elite.std(axis=0) + 1e-3 * (hi - lo)
        self._mean = np.concatenate([best[1:], best[-1:]])  # the plan shifted by one period
        return self._out(best[0])
