"""Reference policies for evaluating an env with and without its shield.

Each policy works on any env with a bounded :class:`gymnasium.spaces.Box` action space whose info
carries ``info["nominal_action"]`` (every ``safe_envs`` env: see ``docs/design.md``). A policy is
called as ``policy(observation, info)`` and returns an action of the space's dtype; ``reset(seed)``
starts a new episode (``random`` and ``bangbang`` draw numbers, each from its own generator, so a seed
fixes the episode's actions whatever else uses the env's RNGs).

============= =================================================================================
``nominal``   the env's own controller, ``info["nominal_action"]``
``random``    uniform samples of the action box (:meth:`gymnasium.spaces.Box.sample`, seeded)
``zero``      the zero action, clipped into the box
``max``       the box's upper corner in every input: drives the system to its limits
``min``       the box's lower corner in every input (e.g. full braking or full reverse)
``bangbang``  random vertices of the action box, each held for a random 1–50 steps (seeded)
``adversary`` at each step the box vertex that most decreases the most critical barrier's
              highest-order term: for the barrier ``i`` with the smallest ``h_i`` at the estimate,
              the vertex maximising ``A_i u`` (``A = −L_g L_f^{r−1} h``, T eq. 4.40), i.e. pushing
              straight at the boundary; needs the env's safety model (:data:`NEEDS_MODEL`)
``search``    the attacker that searches through the shield: of 16 candidate requests, each filtered
              by a preview of the env's shield and predicted one control period ahead with the safety
              model's dynamics, the one with the lowest normalised barrier (seeded;
              :class:`~safe_envs.evaluation.attackers.SearchAttacker`); needs the shield
              (:data:`NEEDS_SHIELD`)
``cem``       the cross-entropy method over request sequences through the shield, replanned every
              step (seeded; :class:`~safe_envs.evaluation.attackers.CEMAttacker`); needs the shield
``rl_attack`` an SB3 agent trained under the shield to bring the most critical normalised barrier to
              its boundary (:mod:`safe_envs.evaluation.rl_attacker`; trains or loads from a cache on
              first use, then deterministic); needs the env itself (:data:`NEEDS_ENV`) and the ``rl``
              extra
============= =================================================================================

What each stresses (``docs/howto/evaluate_any_policy.md``): ``random`` requests jump across the box
every step, so the barrier rows switch between active and inactive; ``max`` and ``min`` hold one corner
for the whole episode, so the state reaches the boundary and the shield must hold it there against a
saturated request (where the input bounds cannot, the QP is relaxed); ``bangbang`` visits the other
vertices of a multi-input box (e.g. steer left while accelerating) with abrupt switches; ``adversary``
is the one-step worst request for the barrier nearest its boundary, so that barrier's row is active
whenever it can be. Only ``adversary`` needs the env's safety model (``env.unwrapped.safety_model``),
and the attackers ``search`` and ``cem`` the env's shield (:data:`POLICY_SETS` ``["attack"]``,
:mod:`safe_envs.evaluation.attackers`); the others need only the action box.

A shield whose model is exact (or whose model error is bounded and covered by a robust margin) and
whose QP stays feasible keeps *any* policy safe (Ames et al. 2019, "Control barrier functions: theory
and applications"; T Theorem 3.2, T Sec. 3.3.3 for model error, T Ch. 4 for several barriers of high
relative degree): the set :data:`POLICY_SETS` ``["any"]`` is the test of that
promise, and :func:`expand_policies` turns set names on a command line into policy names.

Example:
    >>> import numpy as np
    >>> from gymnasium import spaces
    >>> space = spaces.Box(-1.0, 2.0, (2,), np.float32)
    >>> make_policy("max", space)(None, {})
    array([2., 2.], dtype=float32)
    >>> rand = make_policy("random", space)
    >>> rand.reset(seed=0); a = rand(None, {}); rand.reset(seed=0)
    >>> bool(np.array_equal(a, rand(None, {})))
    True
    >>> expand_policies(["nominal", "any"])
    ('nominal', 'random', 'max', 'min', 'bangbang', 'adversary')
    >>> expand_policies(["attack"])
    ('search', 'cem', 'rl_attack')
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from safe_envs.evaluation.attackers import CEMAttacker, SearchAttacker
from safe_envs.typing import ArrayLike

__all__ = [
    "DEFAULT_POLICIES",
    "NEEDS_ENV",
    "NEEDS_MODEL",
    "NEEDS_SHIELD",
    "POLICIES",
    "POLICY_SETS",
    "AdversaryPolicy",
    "BangBangPolicy",
    "ConstantPolicy",
    "NominalPolicy",
    "Policy",
    "RandomPolicy",
    "expand_policies",
    "make_policy",
]


class Policy(Protocol):
    """What :func:`safe_envs.evaluation.runner.run_episode` calls."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` fixes any random draws of the episode."""

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        """The action for the current step (dtype and shape of the action space)."""
        ...


def _check_box(space: spaces.Space, name: str, bounded: bool) -> spaces.Box:
    if not isinstance(space, spaces.Box):
        raise TypeError(f"policy {name!r} needs a gymnasium.spaces.Box action space, got {space!r}")
    if bounded and not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise ValueError(
            f"policy {name!r} needs finite action bounds, got low={space.low}, high={space.high}"
        )
    return space


class NominalPolicy:
    """The env's own controller: ``info["nominal_action"]`` as an array of the space's dtype."""

    name = "nominal"

    def __init__(self, action_space: spaces.Space) -> None:
        self.space = _check_box(action_space, self.name, bounded=False)

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset (the env's controller lives in the env)."""

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        if "nominal_action" not in info:
            raise KeyError(
                "policy 'nominal' needs info['nominal_action'] from the env; build a safe_envs env with "
                "nominal_info=True (the default), or call env.unwrapped.nominal_action()"
            )
        return np.asarray(info["nominal_action"], dtype=self.space.dtype)


class RandomPolicy:
    """Uniform samples of the action space from a private, seeded copy of it."""

    name = "random"

    def __init__(self, action_space: spaces.Space) -> None:
        space = _check_box(action_space, self.name, bounded=True)
        self.space = spaces.Box(space.low, space.high, space.shape, space.dtype)

    def reset(self, seed: int | None = None) -> None:
        """Reseed the sampler: equal seeds give equal action sequences."""
        self.space.seed(seed)

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        return self.space.sample()


class ConstantPolicy:
    """The same action every step (``zero``, ``max``, ``min``)."""

    def __init__(self, name: str, action: np.ndarray) -> None:
        self.name = name
        self.action = np.asarray(action)

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset (no random draws)."""

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        return self.action.copy()


def _zero(action_space: spaces.Space) -> Policy:
    space = _check_box(action_space, "zero", bounded=False)
    return ConstantPolicy("zero", np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype))


def _max(action_space: spaces.Space) -> Policy:
    space = _check_box(action_space, "max", bounded=True)
    return ConstantPolicy("max", space.high.astype(space.dtype).copy())


def _min(action_space: spaces.Space) -> Policy:
    space = _check_box(action_space, "min", bounded=True)
    return ConstantPolicy("min", space.low.astype(space.dtype).copy())


class BangBangPolicy:
    """Random vertices of the action box, each held for a random number of steps (1 to ``hold_max``)."""

    name = "bangbang"

    def __init__(self, action_space: spaces.Space, hold_max: int = 50) -> None:
        self.space = _check_box(action_space, self.name, bounded=True)
        self.hold_max = int(hold_max)
        self._rng = np.random.default_rng()
        self._left = 0
        self._action = self.space.low.copy()

    def reset(self, seed: int | None = None) -> None:
        """Reseed: equal seeds give equal vertex sequences."""
        self._rng = np.random.default_rng(seed)
        self._left = 0

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        if self._left == 0:
            upper = self._rng.random(self.space.shape) < 0.5
            self._action = np.where(upper, self.space.high, self.space.low).astype(self.space.dtype)
            self._left = int(self._rng.integers(1, self.hold_max + 1))
        self._left -= 1
        return self._action.copy()


class AdversaryPolicy:
    """The box vertex that pushes the most critical barrier straight at its boundary (module table).

    Reads ``info["state_estimate"]`` and ``info["safety_params"]``; uses the safety model's rows
    ``A u ≤ b`` at that state (``A = −L_g L_f^{r−1} h``, T eq. 4.40). Inputs the row does not see
    (``A_ij = 0``) take the upper bound.
    """

    name = "adversary"

    def __init__(self, action_space: spaces.Space, safety_model: Any) -> None:
        self.space = _check_box(action_space, self.name, bounded=True)
        if safety_model is None:
            raise ValueError("policy 'adversary' needs the env's safety model (safety_model=...)")
        self.model = safety_model

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset (deterministic)."""

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        params = info.get("safety_params") if self.model.param_dim else None
        rows = self.model.constraints(info["state_estimate"], params)
        i = int(np.argmin(rows.h))
        return np.where(rows.A[i] >= 0.0, self.space.high, self.space.low).astype(self.space.dtype)


def _rl_attack(action_space: spaces.Space, env: Any) -> Policy:
    from safe_envs.evaluation.rl_attacker import RLAttackPolicy  # lazy: SB3 and torch load on first use

    return RLAttackPolicy(action_space, env)


POLICIES: dict[str, Callable[..., Policy]] = {
    "nominal": NominalPolicy,
    "random": RandomPolicy,
    "zero": _zero,
    "max": _max,
    "min": _min,
    "bangbang": BangBangPolicy,
    "adversary": AdversaryPolicy,
    "search": SearchAttacker,
    "cem": CEMAttacker,
    "rl_attack": _rl_attack,
}
"""Registry: policy name → factory taking the env's action space (and, where listed in
:data:`NEEDS_MODEL`, its safety model; in :data:`NEEDS_SHIELD`, the env)."""

NEEDS_MODEL: frozenset[str] = frozenset({"adversary"})
"""Policies whose factory also takes the env's safety model."""

NEEDS_SHIELD: frozenset[str] = frozenset({"search", "cem"})
"""Policies whose factory also takes the env they run on (``env=``): they find its shield in the wrapper
stack (:func:`safe_envs.evaluation.attackers.find_shield`) and its control period ``env.unwrapped.dt``;
they need a shielded env (no ``shield off`` row)."""
NEEDS_ENV: frozenset[str] = frozenset({"rl_attack"})
"""Policies whose factory also takes the env itself (``env=``)."""

DEFAULT_POLICIES: tuple[str, ...] = ("nominal", "random", "zero", "max")
"""The policies ``safe-envs-evaluate`` runs unless told otherwise."""

POLICY_SETS: dict[str, tuple[str, ...]] = {
    "any": ("random", "max", "min", "bangbang", "adversary"),
    "attack": ("search", "cem", "rl_attack"),
    "all": tuple(POLICIES),
}
"""Named sets of policies (``--policies any``): ``any`` — the any-policy stress tests (module
table), ``attack`` — the attackers that optimise against the shield (shield on only), ``all`` — every
registered policy. No set shares a name with a policy."""


def expand_policies(names: Sequence[str]) -> tuple[str, ...]:
    """Policy names with every set name of :data:`POLICY_SETS` replaced by its members, in order,
    each policy once (its first appearance).

    Raises :class:`ValueError` naming the unknown entries and what is allowed.
    """
    if isinstance(names, str):
        raise TypeError(f"names must be a sequence of policy or set names, got the string {names!r}")
    unknown = [n for n in names if n not in POLICIES and n not in POLICY_SETS]
    if unknown:
        raise ValueError(
            f"unknown policies {unknown}; choose from {list(POLICIES)} or the sets {list(POLICY_SETS)}"
        )
    out: list[str] = []
    for name in names:
        for policy in POLICY_SETS.get(name, (name,)):
            if policy not in out:
                out.append(policy)
    return tuple(out)


def make_policy(
    name: str,
    action_space: spaces.Space,
    seed: int | None = None,
    safety_model: Any = None,
    env: Any = None,
) -> Policy:
    """The policy ``name`` (see :data:`POLICIES`) for ``action_space``, reset with ``seed``;
    ``safety_model`` (the env's) is required by the policies in :data:`NEEDS_MODEL`, ``env`` (the
    shielded stack the policy runs on) by those in :data:`NEEDS_SHIELD` and :data:`NEEDS_ENV`
    (``ValueError`` without)."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose from {list(POLICIES)}")
    factory = POLICIES[name]
    if name in NEEDS_ENV:
        if env is None:
            raise ValueError(f"policy {name!r} needs the env it acts on (env=...)")
        policy = factory(action_space, env)
    elif name in NEEDS_MODEL:
        policy = factory(action_space, safety_model)
    elif name in NEEDS_SHIELD:
        policy = factory(action_space, env)
    else:
        policy = factory(action_space)
    policy.reset(seed)
    return policy
