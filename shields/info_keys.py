"""The ``info`` keys an env and a shield exchange: names, dtype, shape, meaning and unit, in one place.

An env tells a shield what it may assume through ``env.unwrapped.safety_model`` and the keys below
(the table "The info contract" of ``docs/design.md`` lists exactly :data:`ENV_KEYS` and
:data:`SHIELD_KEYS`, a test checks it). The constants are the key strings; code that writes or reads a
key uses the constant, so that a misspelt key is a ``NameError`` rather than a silent miss.

* :data:`ENV_KEYS` — in the info of ``reset()`` and every ``step()`` of an env built on the template
  (``safe_envs.core.SafeEnv``; a batched env holds them as length-``N`` arrays);
* :data:`SHIELD_KEYS` — added by ``CBFShield`` on every ``step()`` (``VectorCBFShield``: length-``N``
  arrays with Gymnasium's ``_``-prefixed masks).

Envs add diagnostics of their own (each env page lists them) and the mitigated shield its own
``shield_*`` keys (``docs/shields.md``); those are not part of the contract.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ACTION_CLIPPED",
    "COLLISION",
    "COST",
    "ENV_KEYS",
    "NOMINAL_ACTION",
    "PENETRATION",
    "SAFETY_PARAMS",
    "SHIELD_APPLIED",
    "SHIELD_H",
    "SHIELD_INTERVENED",
    "SHIELD_INTERVENTION",
    "SHIELD_KEYS",
    "SHIELD_REQUESTED",
    "SHIELD_SLACK",
    "SHIELD_SOLVE_TIME_S",
    "SHIELD_STATUS",
    "STATE_ESTIMATE",
    "SUCCESS",
    "VIOLATION",
    "H",
    "InfoKey",
]


@dataclass(frozen=True)
class InfoKey:
    """One key of the contract.

    Attributes:
        name: the key string.
        dtype: ``"float64"``, ``"float32"``, ``"bool"``, ``"float"`` (a Python float), ``"str"``, or
            ``"action"`` (the action space's dtype).
        shape: the shape in symbols (``"(n,)"``, ``"(m,)"``, ``"(n_barriers,)"``, ``"(param_dim,)"``),
            ``"()"`` for a scalar, ``"action"`` for the action space's shape.
        meaning: one line; ``docs/design.md`` gives the whole definition.
        unit: the unit (``"-"`` for flags and names; ``"per env"`` where the env page says).
        always: ``True`` when every info carries it; ``False`` when it depends on the env (parameters,
            bodies, the nominal flag).
    """

    name: str
    dtype: str
    shape: str
    meaning: str
    unit: str
    always: bool = True


STATE_ESTIMATE = "state_estimate"
NOMINAL_ACTION = "nominal_action"
ACTION_CLIPPED = "action_clipped"
H = "h"
COST = "cost"
VIOLATION = "violation"
SUCCESS = "success"
SAFETY_PARAMS = "safety_params"
COLLISION = "collision"
PENETRATION = "penetration"

SHIELD_REQUESTED = "shield_requested"
SHIELD_APPLIED = "shield_applied"
SHIELD_INTERVENED = "shield_intervened"
SHIELD_INTERVENTION = "shield_intervention"
SHIELD_STATUS = "shield_status"
SHIELD_SLACK = "shield_slack"
SHIELD_SOLVE_TIME_S = "shield_solve_time_s"
SHIELD_H = "shield_h"

ENV_KEYS: tuple[InfoKey, ...] = (
    InfoKey(STATE_ESTIMATE, "float64", "(n,)", "the state a controller may know now", "per env"),
    InfoKey(
        NOMINAL_ACTION,
        "float32",
        "action",
        "the env's nominal controller's action for that estimate",
        "action units",
        always=False,
    ),
    InfoKey(ACTION_CLIPPED, "bool", "()", "the step's action lay outside the box and was clipped", "-"),
    InfoKey(H, "float64", "(n_barriers,)", "every barrier on the true state and parameters", "per barrier"),
    InfoKey(COST, "float", "()", "1.0 if any h < -1e-9, else 0.0", "1"),
    InfoKey(VIOLATION, "bool", "()", "cost > 0", "-"),
    InfoKey(SUCCESS, "bool", "()", "task accomplished, as the env defines it", "-"),
    InfoKey(
        SAFETY_PARAMS,
        "float64",
        "(param_dim,)",
        "the parameters the safety model needs this step",
        "per env",
        always=False,
    ),
    InfoKey(COLLISION, "bool", "()", "geometric contact where the env has bodies", "-", always=False),
    InfoKey(PENETRATION, "float", "()", "depth of the worst contact, where computed", "m", always=False),
)
"""The env's keys, in the order of ``docs/design.md``."""

SHIELD_KEYS: tuple[InfoKey, ...] = (
    InfoKey(SHIELD_REQUESTED, "float64", "(m,)", "the policy's request", "action units"),
    InfoKey(SHIELD_APPLIED, "action", "(m,)", "the action passed to env.step", "action units"),
    InfoKey(SHIELD_INTERVENED, "bool", "()", "||applied - requested||_2 > intervention_tol", "-"),
    InfoKey(SHIELD_INTERVENTION, "float", "()", "that Euclidean norm", "action units"),
    InfoKey(SHIELD_STATUS, "str", "()", "the filter's status (shields.backends.Status)", "-"),
    InfoKey(
        SHIELD_SLACK,
        "float",
        "()",
        "largest slack on a barrier row, rows scaled to unit norm",
        "action units",
    ),
    InfoKey(SHIELD_SOLVE_TIME_S, "float", "()", "wall time of constraint build + QP", "s"),
    InfoKey(SHIELD_H, "float64", "(n_barriers,)", "barrier values at the estimate", "per barrier"),
)
"""The keys ``CBFShield`` adds, in the order of ``docs/design.md``."""
