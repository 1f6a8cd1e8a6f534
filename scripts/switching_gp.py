"""The batch multi-output GP shield (T ch. 6) on ``safe_envs/ACCSwitching-v1``: setup, learning, evaluation.

The shield's nominal model is the *dry* road everywhere (``ROAD_MODES["dry"]``); what it knows of the
road is the layout (the env's ice segments, the surface's braking coefficient ``c_d`` and force bound),
as a map-aware ACC would: the active region (surface under the ego) selects the residual GPs and the
input box, and the ice braking barrier is enforced from ``preview_s · v`` before an ice patch (the
same preview as the env's ``oracle_preview`` model). The dynamics on ice are *not* known: the GP
learns the CLF and CBF residuals per region from logged episodes.

Rows of the union model (all relative degree 1, ``x = [p, v, z]``, ``p = [v_lead]``, action ``a``,
force ``4855.95 N · a``):

* ``clf``: ``−V``, ``V = (v − v_d)²`` with rate 5 (Ames et al. 2014): ``−V̇ − 5 V ≥ 0``, soft;
* ``headway``: ``z − T_h v``; ``braking_dry`` / ``braking_ice``: ``z − T_h v − (v_lead − v)²/(2 c_d g)``
  with ``c_d = 0.3`` / ``0.1`` (rate ``cbf_rate``).

At a step whose hold period crosses a surface boundary the hard cones of both surfaces are enforced;
the CBF rows carry a margin of 0.01 m/s (see :func:`make_mogp_shield`).

The report (data seeds ``1_000_000 …``, policies cycled; evaluation seeds from 0)::

    python -m scripts.switching_gp --methods mogp --seed0 0 --seeds 100 --policies nominal,max
    python -m scripts.switching_gp --methods nominal,oracle_preview,layout_nominal --seed0 0 --seeds 100

``layout_nominal`` is this shield without residuals (the layout alone). The same methods run in
``scripts/reproduce_learning.py --settings switching``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs import evaluation
from safe_envs.acc import ROAD_MODES
from shields import Barrier, ControlAffineModel, SafetyModel
from shields.learning.switching import SwitchingResidualGP
from shields.learning.switching_shield import SwitchingGPShield

__all__ = ["EpisodeResult", "make_mogp_shield", "run_episode", "switching_union_model"]

CLF_RATE = 5.0
REGIONS = ("dry", "ice")


def switching_union_model(action_scale: float, cbf_rate: float = 5.0) -> SafetyModel:
    """The dry nominal ACC model with rows ``[clf, headway, braking_dry, braking_ice]`` (see module)."""
    P = ROAD_MODES["dry"]

    def f(x: Any, p: Any) -> list[Any]:
        v = x[1]
        return [v, -(P.f0 + P.f1 * v + P.f2 * v * v) / P.mass, p[0] - v]

    def g(x: Any, p: Any) -> list[list[float]]:
        return [[0.0], [action_scale / P.mass], [0.0]]

    def braking(c_d: float) -> Any:
        return lambda x, p: x[2] - P.T_h * x[1] - (p[0] - x[1]) ** 2 / (2 * c_d * P.g)

    model = ControlAffineModel(
        "acc_switch_gp",
        3,
        1,
        f=f,
        g=g,
        u_low=[-P.u_max / action_scale],
        u_high=[P.u_max / action_scale],
        param_dim=1,
        state_names=("p", "v", "z"),
        input_names=("a",),
        param_names=("v_lead",),
    )
    rows = [
        Barrier("clf", lambda x, p: -((x[1] - P.vd) ** 2), [CLF_RATE], "cbf", units="m^2/s^2"),
        Barrier("headway", lambda x, p: x[2] - P.T_h * x[1], [cbf_rate], "cbf", units="m"),
        Barrier("braking_dry", braking(ROAD_MODES["dry"].c_d), [cbf_rate], "cbf", units="m"),
        Barrier("braking_ice", braking(ROAD_MODES["ice"].c_d), [cbf_rate], "cbf", units="m"),
    ]
    return SafetyModel(model, rows, name="acc_switch_gp")


def make_mogp_shield(
    env: gym.Env,
    *,
    learn: bool = True,
    beta: float = 2.326,
    soft_penalty: float = 1e-6,
    margin: float = 0.01,
    max_points: int = 150,
    predictor: SwitchingResidualGP | None = None,
) -> SwitchingGPShield:
    """The shield on ``env`` (an ``ACCSwitching-v1`` with ``shield_model="dry"``); ``learn=False``:
    the same layout-aware filter on the nominal rows alone (no residual model); ``predictor``: reuse
    a fitted one (same layout) instead of a fresh one.

    ``soft_penalty`` ``ρ`` (per (m/s)⁴/s², in squared action units): the default ``1e-6`` lets the
    request dominate the CLF (a CLF shortfall of 100 m²/s³ costs as much as 0.1 of the action range),
    as a shield of a given policy should; ``1e-2`` with a zero request is the min-norm CLF–CBF
    controller of T ch. 6. ``margin`` (m/s, on the CBF rows): 0.01, so that the steady state at the
    boundary sits ``margin/α = 2 mm`` inside the safe set instead of at the GP's interpolation error.
    """
    base = env.unwrapped
    scale = float(base.action_scale)
    preview = float(base.preview_s)
    sm = switching_union_model(scale, float(getattr(base, "cbf_rate", 5.0)))

    def region(x: np.ndarray, p: np.ndarray) -> int:
        return REGIONS.index(base.mode_at(float(x[0])))

    def active(x: np.ndarray, p: np.ndarray) -> np.ndarray:
        ice_ahead = base.mode_ahead(float(x[0]), max(float(x[1]), 0.0) * preview) == "ice"
        return np.array([True, True, True, ice_ahead])

    dt = float(base.dt)

    def step_regions(x: np.ndarray, p: np.ndarray) -> list[int]:
        ahead = float(x[0]) + max(float(x[1]), 0.0) * dt  # where the ego is at the end of the hold
        return [REGIONS.index(base.mode_at(float(x[0]))), REGIONS.index(base.mode_at(ahead))]

    boxes = [(-ROAD_MODES[q].u_max / scale, ROAD_MODES[q].u_max / scale) for q in REGIONS]
    if predictor is None:
        predictor = SwitchingResidualGP(region, len(REGIONS), sm.n_barriers, 1, (1, 3), max_points=max_points)
    return SwitchingGPShield(
        env,
        sm,
        predictor if learn else None,
        region=region,
        step_regions=step_regions,
        soft=(0,),
        active=active,
        boxes=boxes,
        beta=beta,
        soft_penalty=soft_penalty,
        margin=margin,
    )


@dataclass
class EpisodeResult:
    """One episode: whether it violated, steps, interventions, mean correction ``‖u − u_req‖``, shield
    time per step (s), min true h (m), relaxed steps."""

    violated: bool
    steps: int
    interventions: int
    correction: float
    step_time_s: float
    min_h: float
    relaxed: int


POLICIES = ("nominal", "max", "random")


def run_episode(env: gym.Env, seed: int, policy: str = "nominal") -> EpisodeResult:
    """One episode through whatever shield wraps ``env``: ``nominal`` (the env's CLF controller,
    ``info["nominal_action"]``), ``max`` (the largest action) or ``random`` (uniform, seeded) — the
    policies of :mod:`safe_envs.evaluation.policies`, run by :func:`safe_envs.evaluation.run_episode`."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    acc = {"viol": False, "iv": 0, "relaxed": 0, "t_sh": 0.0, "corr": 0.0, "min_h": np.inf}

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        acc["viol"] |= bool(info["cost"] > 0)
        acc["iv"] += bool(info.get("shield_intervened", False))
        acc["corr"] += float(info.get("shield_intervention", 0.0))
        acc["relaxed"] += info.get("shield_status", "optimal") == "relaxed"
        acc["t_sh"] += float(info.get("shield_solve_time_s", 0.0))
        acc["min_h"] = min(acc["min_h"], float(np.min(info["h"])))

    n = evaluation.run_episode(env, policy, seed, on_step=on_step).steps
    return EpisodeResult(
        bool(acc["viol"]),
        n,
        int(acc["iv"]),
        acc["corr"] / max(n, 1),
        acc["t_sh"] / max(n, 1),
        acc["min_h"],
        int(acc["relaxed"]),
    )


def learn(
    shield: SwitchingGPShield,
    data_seeds: list[int],
    policies: tuple[str, ...] = ("nominal",),
    *,
    holdout: float = 0.0,
    delta: float = 0.01,
) -> list[EpisodeResult]:
    """Episodic learning: one episode per seed (policies cycled), each under the shield fitted on the
    data so far (the first on the nominal rows alone), then refit the predictor on all data.

    ``holdout`` (a fraction, from the second episode on): each fit holds out that share of the data
    episodes (seeded by the first data seed) and stores the held-out coverage and the conformal ``β``
    at ``delta`` on ``shield.predictor.calibration`` (:mod:`shields.learning.calibration`)."""
    out = []
    shield.record = True
    for k, s in enumerate(data_seeds):
        out.append(run_episode(shield, s, policies[k % len(policies)]))
        if shield.predictor is not None:
            if holdout and k >= 1:
                shield.predictor.fit(shield.dataset(), holdout=holdout, seed=data_seeds[0], delta=delta)
            else:
                shield.predictor.fit(shield.dataset())
    shield.record = False
    return out


def eval_coverage(
    shield: SwitchingGPShield, seeds: list[int], policy: str
) -> tuple[list[EpisodeResult], Any]:
    """:func:`run_episode` on ``seeds`` with the shield recording, then the coverage of its bound
    ``Δ ≥ μ − βσ`` on those evaluation transitions (never fitted on) at its ``β``
    (:func:`shields.learning.calibration.coverage`); the recorded data are cleared before and after."""
    from shields.learning.calibration import coverage

    assert shield.predictor is not None
    shield.clear_data()
    shield.record = True
    try:
        res = [run_episode(shield, s, policy) for s in seeds]
        cov = coverage(shield.predictor, shield.dataset(), shield.beta)
    finally:
        shield.record = False
        shield.clear_data()
    return res, cov


def summarize(res: list[EpisodeResult]) -> dict[str, float]:
    """Violating episodes, min h, intervention rate, mean correction, relaxed steps, µs per step."""
    steps = sum(r.steps for r in res)
    return {
        "episodes": len(res),
        "violating": int(sum(r.violated for r in res)),
        "min_h": float(min(r.min_h for r in res)),
        "intervention_rate": sum(r.interventions for r in res) / steps,
        "mean_correction": float(np.mean([r.correction for r in res])),
        "relaxed_steps": int(sum(r.relaxed for r in res)),
        "shield_us_per_step": 1e6 * float(np.mean([r.step_time_s for r in res])),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--data", type=int, default=5, help="data episodes")
    ap.add_argument("--data-seed0", type=int, default=1_000_000, help="first data-collection seed")
    ap.add_argument("--data-policies", default="nominal,max,random", help="policies of the data episodes")
    ap.add_argument("--seeds", type=int, default=100, help="evaluation episodes per policy")
    ap.add_argument("--seed0", type=int, default=100000, help="first evaluation seed")
    ap.add_argument("--policies", default="nominal,max", help="evaluation policies")
    ap.add_argument("--methods", default="nominal,oracle_preview,layout_nominal,mogp")
    ap.add_argument("--json", default="", help="write the table as JSON here")
    ap.add_argument("--holdout", type=float, default=0.0, help="fraction of data episodes held out per fit")
    ap.add_argument(
        "--conformal", action="store_true", help="mogp: beta = the split-conformal one (needs --holdout)"
    )
    ap.add_argument(
        "--delta", type=float, default=0.01, help="risk of the held-out coverage / conformal beta"
    )
    args = ap.parse_args(argv)
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    data_seeds = list(range(args.data_seed0, args.data_seed0 + args.data))
    if set(seeds) & set(data_seeds):
        raise SystemExit("data and evaluation seeds must be disjoint")
    if args.conformal and not args.holdout:
        raise SystemExit("--conformal needs --holdout (e.g. 0.2)")
    from shields import CBFShield

    table: dict[str, dict] = {}
    cols = (
        "violating | min h (m) | intervention rate | mean correction | relaxed steps | shield µs/step | "
        "coverage (hard rows)"
    )
    print(f"| method | policy | episodes | {cols} |\n|---|---|---|---|---|---|---|---|---|---|", flush=True)
    for method in args.methods.split(","):
        t0 = time.perf_counter()
        if method in ("nominal", "oracle_preview"):
            model = "dry" if method == "nominal" else method
            env: gym.Env = CBFShield(gym.make("safe_envs/ACCSwitching-v1", shield_model=model))
        elif method in ("layout_nominal", "mogp"):
            env = make_mogp_shield(gym.make("safe_envs/ACCSwitching-v1"), learn=method == "mogp")
            if method == "mogp":
                pols = tuple(args.data_policies.split(","))
                data = learn(env, data_seeds, pols, holdout=args.holdout, delta=args.delta)  # type: ignore[arg-type]
                table["mogp_data"] = {"seeds": data_seeds, "policies": pols, **summarize(data)}
                print(f"<!-- data episodes {data_seeds} ({pols}): {summarize(data)} -->", flush=True)
                cal = env.predictor.calibration  # type: ignore[attr-defined]
                if cal is not None:
                    table["mogp_calibration"] = cal.as_dict()
                    print(f"<!-- {cal.summary()} -->", flush=True)
                    if args.conformal:
                        env.beta = cal.conformal_beta  # type: ignore[attr-defined]
        else:
            raise SystemExit(f"unknown method {method!r}")
        for pol in args.policies.split(","):
            cov_col = "—"
            if method == "mogp":
                res, cov = eval_coverage(env, seeds, pol)  # type: ignore[arg-type]
                row = summarize(res)
                hard = [i for i, n in enumerate(cov.output_names) if n != "clf" and cov.n[i] > 0]
                hard_cov = float(
                    sum(cov.per_row[i] * cov.n[i] for i in hard) / max(sum(cov.n[i] for i in hard), 1)
                )
                row |= {"coverage_hard_rows": hard_cov, "coverage": cov.as_dict()}
                cov_col = f"{hard_cov:.4f} (β {cov.beta:.3f})"
            else:
                row = summarize([run_episode(env, s, pol) for s in seeds])
            table[f"{method}/{pol}"] = row
            print(
                f"| {method} | {pol} | {row['episodes']} | {row['violating']} | {row['min_h']:.4f} | "
                f"{row['intervention_rate']:.3f} | {row['mean_correction']:.3f} | {row['relaxed_steps']} | "
                f"{row['shield_us_per_step']:.0f} | {cov_col} |",
                f"<!-- {time.perf_counter() - t0:.0f} s -->",
                flush=True,
            )
        env.close()
    if args.json:
        import json

        with open(args.json, "w") as fh:
            json.dump(table, fh, indent=1)


if __name__ == "__main__":
    main()
