"""Shield speed benchmark: our per-step cost next to a cvxpy reference, in one run.

Problems:

* ``acc`` — ACC-v2's safety model (1 input, barriers headway + braking; ``docs/envs/acc.md``), states
  from a shielded ``max``-policy episode so that the constraints are active;
* ``suspension`` — ActiveSuspension-v2's safety model (1 input, two travel barriers of relative degree
  2; ``docs/envs/suspension.md``), states from shielded ``max``-policy episodes over the bump;
* ``quadrotor`` — QuadrotorVIO-v2's safety model (2 inputs, the superellipse ECBF of relative degree 2, Q eq. 1;
  ``docs/envs/quadrotor.md``), states from a shielded ``max``-policy flight;
* ``ttr16`` — the multi-steering tractor-trailer's safety model of the thesis, 8 obstacles
  (:func:`safe_envs.tractor_trailer.ttr_safety_model`, T eq. 4.41 and 4.44; ``docs/envs/tractor_trailer.md``)
* ``ttr26`` — the env's any-policy MSTTR model on the same states: the 16 obstacle rows in metres plus
  the ten state-set rows, normalised actions and the env's QP weights (the cost of the extra barriers)
  with 8 obstacles: 8 states, 3 inputs, 8 × (tractor barrier, relative degree 3 + trailer barrier,
  relative degree 2) = 16 rows, random states near the obstacles.

For each we time, over many steps, (i) ``CBFShield.filter_action`` — the whole shield step: input
checks, constraint construction from the state, QP, info — and (ii) the reference: a cvxpy problem built
once with ``Parameter`` s for ``A``, ``b`` and ``u_req`` and re-solved each step by OSQP with solution
polishing (the approach of the thesis and of public CBF toolboxes). The reference is *given* our
``A, b`` (its constraint-construction time is not counted), so the ratio favours the reference. Both
actions must agree within 1e-6.

Also: the raw QP backends on the same problems (why ``daqp`` is the default), and the vector shield's
cost per env at N = 1, 64, 1024.

Then (sections ``throughput`` and ``ray``, :mod:`safe_envs.tools.throughput`): the env throughput
table — a single step bare and shielded next to Pendulum-v1, and env-steps/s of the ``SyncVectorEnv``
and the natively batched env, bare and shielded — and the Ray speed-up of an evaluation grid of
``4 × ray_seeds`` ACC-v2 episodes (policies nominal and max, shield off/on) on a local instance, with the
check that its rows equal the serial ones (:func:`compare_backends`).

Section ``tractor``: the natively batched tractor-trailer (``TractorTrailerTurn-v2``, N = 1024, random
actions, bare) in env-steps/s by CPU and wall time, with the nominal MPC off (``nominal_info=False``) and
on (:func:`bench_tractor`).

Section ``fused``: the batched shielded ACC step at ``N = 4096`` (``VectorCBFShield`` on
:class:`~safe_envs.acc.vector.ACCVectorEnv`, ``randomize_start=True``, ``nominal_info=False``: what the
reference computes) next to (i) the fused compiled reference of the same arithmetic
(:func:`safe_envs.acc.fused.reference_step`: one numba kernel for the rows, the QP, the plant, the
barriers and the reward) and (ii) Gymnasium's ``CartPoleVectorEnv``, the three timed in blocks of
``fused_steps`` steps, interleaved round by round, CPU time (``time.process_time``), medians and the
ratios of the medians (:func:`bench_fused`). Needs the ``fast`` extra (numba; skipped with a note
without it).

Run: ``safe-envs-bench`` (``--sections``, ``--steps``, ``--quick``, ``--json PATH``; docs/howto/benchmarks.md).
The shield section needs the ``bench`` extra (cvxpy), the Ray section the ``ray`` extra (skipped, with a
note, without it).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.core.validation import check_positive_int
from safe_envs.evaluation.config import option
from safe_envs.evaluation.io import write_json
from safe_envs.evaluation.runner import check_env_ids
from safe_envs.evaluation.summary import Column, format_table
from safe_envs.tools import throughput
from safe_envs.tractor_trailer import ttr_safety_model
from safe_envs.tractor_trailer.safety_model import ANY_POLICY
from shields import CBFShield, QPFilter, SafetyModel, VectorCBFShield, available_solvers, get_safety_model
from shields.batch import solve_batch

__all__ = [
    "BenchConfig",
    "bench_fused",
    "bench_problem",
    "bench_vector",
    "env_states",
    "run",
    "ttr16_model",
    "ttr26_model",
]


def ttr16_model() -> SafetyModel:
    """The MSTTR safety model with 8 obstacles (16 barriers; cached by ``ttr_safety_model``)."""
    return ttr_safety_model("multi", n_obstacles=8)


def ttr26_model() -> SafetyModel:
    """The env's any-policy MSTTR safety model with 8 obstacles (16 obstacle and 10 state-set barriers,
    normalised actions; :data:`~safe_envs.tractor_trailer.safety_model.ANY_POLICY`) without its 28
    derived sampled-data rows (``sampled=False``, the 0.2.0 model; the full model's cost:
    ``python -m scripts.tt_sampled_data --bench``)."""
    return ttr_safety_model("multi", n_obstacles=8, normalized=True, **{**ANY_POLICY, "sampled": False})


class _StateEnv(gym.Env):
    """Minimal env carrying a safety model, so the real CBFShield code path is timed. Its reset info is
    :attr:`info`, one dict the bench rewrites before each timed call: the shield reads the state and
    parameters from the info its env gave it last (the agreement check with the reference would show a
    shield that did not see the new state)."""

    def __init__(self, model: SafetyModel) -> None:
        self.safety_model = model
        self.action_space = gym.spaces.Box(model.u_low, model.u_high, dtype=np.float64)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
        self.info: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        return np.zeros(1, np.float32), self.info

    def step(self, action: Any) -> Any:  # pragma: no cover - not used
        raise NotImplementedError


def _states_at_reset(env: Any, infos: dict[str, Any]) -> Any:
    """``env`` (a vector env) whose reset infos are the given states and parameters (the vector shield
    reads the batch's states from the infos of the last reset or step), so a timed ``filter_actions``
    filters at those states. Built on call: ``gymnasium.vector.VectorWrapper`` exists from Gymnasium 1.0
    on, and this module is imported under 0.29 too (the console scripts)."""

    class StatesAtReset(gym.vector.VectorWrapper):
        def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
            obs, _ = self.env.reset(**kwargs)
            return obs, dict(infos)

    return StatesAtReset(env)


def ttr16_states(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random MSTTR states ``[x1, y1, v, a, θ, ψ, δ1, δ2]`` at the origin, 8 obstacles each 9–30 m
    away (parameters ``p``) and requested inputs up to 1.5 × the input bounds."""
    X = np.zeros((n, 8))
    X[:, 2] = rng.uniform(1.0, 4.0, n)
    X[:, 3] = rng.uniform(-0.5, 0.5, n)
    X[:, 4] = rng.uniform(-np.pi, np.pi, n)
    X[:, 5] = rng.uniform(-0.5, 0.5, n)
    X[:, 6:] = rng.uniform(-0.5, 0.5, (n, 2))
    ang = rng.uniform(0, 2 * np.pi, (n, 8))
    rad = rng.uniform(9.0, 30.0, (n, 8))
    P = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=2).reshape(n, 16)
    model = ttr16_model()
    U = rng.uniform(model.u_low, model.u_high, (n, 3)) * 1.5
    return X, P, U


def env_states(
    env_id: str, n: int, env_kwargs: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, SafetyModel]:
    """``n`` states and parameters of shielded ``max``-policy episodes of ``env_id`` (seeds 0, 1, …),
    the requested input (the model's upper input bound, the action the episodes requested: the envs
    here act in the model's units) and the env's safety model. Parameters are ``(n, 0)`` for a model
    without them."""
    env = CBFShield(gym.make(env_id, **(env_kwargs or {})))
    model = get_safety_model(env)
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"env {env_id!r} needs a Box action space, got {space!r}")
    u_max = np.asarray(space.high, dtype=space.dtype)
    X: list[np.ndarray] = []
    P: list[np.ndarray] = []
    seed = 0
    while len(X) < n:
        _, info = env.reset(seed=seed)
        seed += 1
        done = False
        while not done and len(X) < n:
            X.append(info["state_estimate"])
            P.append(np.asarray(info["safety_params"]) if model.param_dim else np.zeros(0))
            _, _, term, trunc, info = env.step(u_max)
            done = term or trunc
    env.close()
    U = np.repeat(np.asarray(model.u_high, dtype=float)[None, :], n, axis=0)
    return np.array(X), np.array(P), U, model


def acc_states(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, SafetyModel]:
    """``n`` states and parameters of shielded ``max``-policy ACC-v2 episodes (seeds 0, 1, …), the
    requested input ``u = 1`` and the env's safety model."""
    return env_states("safe_envs/ACC-v2", n, {"randomize_start": True})


def _stats(times: list[float]) -> tuple[float, float]:
    """Median and 90th percentile of ``times`` (s), in µs."""
    arr = np.asarray(times) * 1e6
    return float(np.median(arr)), float(np.percentile(arr, 90))


def time_calls(fn: Callable[[int], object], n: int, repeats: int = 1) -> list[float]:
    """Wall time (s) of ``fn(i)`` for ``i = 0 … n−1``, each the mean of ``repeats`` calls."""
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn(i)
        out.append((time.perf_counter() - t0) / repeats)
    return out


def cvxpy_reference(
    m: int, k: int, lo: np.ndarray, hi: np.ndarray, weights: np.ndarray | None = None
) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None]:
    """The reference ``(A, b, u_req) ↦ argmin ‖u − u_req‖²_W s.t. A u ≤ b, lo ≤ u ≤ hi`` (``None`` if
    infeasible; ``W = diag(weights)``, identity by default): one cvxpy problem with ``Parameter`` s,
    re-solved by OSQP with polishing."""
    import cvxpy as cp

    u = cp.Variable(m)
    A = cp.Parameter((k, m))
    b = cp.Parameter(k)
    ur = cp.Parameter(m)
    sw = np.ones(m) if weights is None else np.sqrt(np.asarray(weights, dtype=float))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(sw, u - ur))), [A @ u <= b, u >= lo, u <= hi])
    # OSQP with solution polishing: exact on the active set (Clarabel's interior point stops ~5e-6
    # short of a bound here even at tight tolerances)

    def solve(Ai: np.ndarray, bi: np.ndarray, ui: np.ndarray) -> np.ndarray | None:
        A.value, b.value, ur.value = Ai, bi, ui
        prob.solve(solver="OSQP", eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=200_000)
        return None if u.value is None else np.asarray(u.value)

    return solve


def bench_problem(
    name: str, model: SafetyModel, X: np.ndarray, P: np.ndarray, U: np.ndarray, steps: int
) -> dict[str, Any]:
    """Time the whole shield step, the constraint construction, the cvxpy reference and each QP
    backend on the states ``X``, parameters ``P`` and requests ``U``; check agreement with the
    reference (both infeasible, or ``max |Δu|``)."""
    base = _StateEnv(model)
    env = CBFShield(base)
    env.reset()  # the shield now reads its states from base.info
    nb, m = model.n_barriers, model.input_dim
    lo, hi = env.filter.u_low, env.filter.u_high
    ref = cvxpy_reference(m, nb, lo, hi, model.input_weights)
    state = base.info

    def ours(i: int) -> tuple[np.ndarray, dict[str, Any]]:
        state["state_estimate"], state["safety_params"] = X[i], P[i]
        return env.filter_action(U[i])

    def build(i: int) -> object:
        return model.evaluate(X[i], P[i])

    rows = [model.constraints(X[i], P[i]) for i in range(steps)]

    def theirs(i: int) -> np.ndarray | None:
        return ref(rows[i].A, rows[i].b, U[i])

    for i in range(min(50, steps)):  # warm-up (compilation, caches)
        ours(i)
        theirs(i)
    t_ours = time_calls(ours, steps)
    t_build = time_calls(build, steps, repeats=10)
    n_ref = min(steps, 400)
    t_ref = time_calls(theirs, n_ref)
    max_diff, n_active, n_infeasible = 0.0, 0, 0
    for i in range(n_ref):
        u_ours, info = ours(i)
        u_ref = theirs(i)
        n_active += int(info["shield_intervened"])
        if u_ref is None or info["shield_status"] != "optimal":
            # both must call it infeasible; our relaxation is not what cvxpy solves
            assert u_ref is None and info["shield_status"] != "optimal", (i, info["shield_status"])
            n_infeasible += 1
            continue
        max_diff = max(max_diff, float(np.max(np.abs(u_ours - u_ref))))
    solvers = {}
    names = available_solvers()  # every registered backend that imports here, from the registry
    for solver in [n for n in names if ":" not in n] + [n for n in names if n == "qpsolvers:daqp"]:
        try:
            flt = QPFilter(lo, hi, weights=model.input_weights, solver=solver)
        except (ImportError, ValueError):
            continue

        def solve(i: int, flt: QPFilter = flt) -> object:
            return flt.solve(U[i], rows[i].A, rows[i].b)

        t = time_calls(solve, min(steps, 1000))
        dev = 0.0
        for i in range(0, n_ref, 4):
            res, u_ref = flt.solve(U[i], rows[i].A, rows[i].b), ref(rows[i].A, rows[i].b, U[i])
            if u_ref is not None and res.status == "optimal":
                dev = max(dev, float(np.max(np.abs(res.u - u_ref))))
        solvers[solver] = {"median_us": _stats(t)[0], "p90_us": _stats(t)[1], "max_dev_vs_ref": dev}
    med, p90 = _stats(t_ours)
    rmed, rp90 = _stats(t_ref)
    return {
        "problem": name,
        "inputs": m,
        "barriers": nb,
        "relative_degrees": sorted(set(model.relative_degrees)),
        "shield_step_median_us": med,
        "shield_step_p90_us": p90,
        "build_median_us": _stats(t_build)[0],
        "cvxpy_median_us": rmed,
        "cvxpy_p90_us": rp90,
        "speedup": rmed / med,
        "max_abs_diff": max_diff,
        "agree_1e-6": max_diff <= 1e-6,
        "active_fraction": n_active / n_ref,
        "infeasible_fraction": n_infeasible / n_ref,
        "solvers": solvers,
    }


def bench_vector(
    name: str,
    model: SafetyModel,
    X: np.ndarray,
    P: np.ndarray,
    U: np.ndarray,
    sizes: tuple[int, ...] = (1, 64, 1024),
    use_env: bool = False,
) -> list[dict[str, Any]]:
    """Cost of one batched shield step for ``N`` in ``sizes``: the :class:`~shields.VectorCBFShield`
    over ACC-v2 copies (``use_env``) or the batched constraints + :func:`shields.batch.solve_batch`."""
    out = []
    flt = QPFilter(model.u_low, model.u_high)
    for n in sizes:
        idx = np.arange(n) % X.shape[0]
        Xn, Pn, Un = X[idx], P[idx], U[idx]
        if use_env:
            sync = gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2")] * n)
            venv = VectorCBFShield(_states_at_reset(sync, {"state_estimate": Xn, "safety_params": Pn}))
            venv.reset(seed=0)  # the shield now filters at the states Xn, Pn

            def shield_step(_i: int, venv: VectorCBFShield = venv, Un: np.ndarray = Un) -> object:
                return venv.filter_actions(Un.astype(np.float32))

            call: Callable[[int], object] = shield_step
        else:

            def batch_step(_i: int, Xn: np.ndarray = Xn, Pn: np.ndarray = Pn, Un: np.ndarray = Un) -> object:
                c = model.constraints_batch(Xn, Pn)
                return solve_batch(flt, Un, c.A, c.b)

            call = batch_step

        reps = max(3, 3000 // n)
        call(0)
        t = time_calls(call, reps)
        med = float(np.median(t)) * 1e6
        out.append({"problem": name, "N": n, "median_us_total": med, "median_us_per_env": med / n})
    return out


SECTIONS = ("shield", "throughput", "fused", "ray", "tractor")


@dataclass(frozen=True)
class BenchConfig:
    """Settings of ``safe-envs-bench``."""

    sections: tuple[str, ...] = option(SECTIONS, "what to run", choices=SECTIONS)
    steps: int = option(3000, "timed shield steps per problem")
    envs: tuple[str, ...] = option(
        throughput.DEFAULT_ENVS, "env ids of the throughput table (base ids: it times them bare and shielded)"
    )
    num_envs: tuple[int, ...] = option((1024, 4096), "batch sizes N of the vector throughput table")
    sync_max_envs: int = option(256, "sub-envs of the SyncVectorEnv reference (min(N, this))")
    step_repeats: int = option(5, "alternating repeats of the single-step timing (medians)")
    ray_seeds: int = option(50, "episodes per cell of the Ray grid (4 cells: nominal/max × shield off/on)")
    ray_cpus: int = option(2, "CPUs of the local Ray instance")
    fused_envs: int = option(4096, "batch size N of the fused-step comparison")
    fused_steps: int = option(50, "vector steps per timed block of the fused-step comparison")
    fused_rounds: int = option(7, "interleaved rounds of the fused-step comparison (medians)")
    fused_seed: int = option(0, "seed of the fused-step comparison (starts, actions)")
    quick: bool = option(False, "few steps, N = 16, a 4-episode Ray grid (smoke test)")
    json: str | None = option(None, "write results to this JSON file")

    def __post_init__(self) -> None:
        names = ("steps", "sync_max_envs", "step_repeats", "ray_seeds", "ray_cpus")
        for name in (*names, "fused_envs", "fused_steps", "fused_rounds"):
            check_positive_int(name, getattr(self, name))
        bad = [s for s in self.sections if s not in SECTIONS]
        if bad or not self.sections:
            raise ValueError(f"sections must be a non-empty subset of {SECTIONS}, got {self.sections!r}")
        if any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in self.num_envs):
            raise ValueError(f"num_envs must be ints >= 1, got {self.num_envs!r}")
        object.__setattr__(self, "envs", check_env_ids(self.envs))  # registered, not shielded twice


SINGLE_COLUMNS = (
    Column("problem", "problem", "{:<10}"),
    Column("inputs", "m", "{:>2}"),
    Column("barriers", "rows", "{:>4}"),
    Column("shield_step_median_us", "shield med µs", "{:>13.1f}"),
    Column("shield_step_p90_us", "p90", "{:>7.1f}"),
    Column("build_median_us", "build µs", "{:>8.2f}"),
    Column("cvxpy_median_us", "cvxpy med µs", "{:>12.1f}"),
    Column("cvxpy_p90_us", "p90", "{:>7.1f}"),
    Column("speedup", "ratio", "{:>5.0f}x", width=6),
    Column("max_abs_diff", "max|Δu|", "{:>9.1e}"),
    Column("active_fraction", "active", "{:>6.2f} (infeasible {row[infeasible_fraction]:.2f})", width=6),
)
SOLVER_COLUMNS = (
    Column("problem", fmt="{:<10}"),
    Column("solver", fmt="{:<16}"),
    Column("median_us", fmt="{:>8.1f}"),
    Column("p90_us", fmt="{:>8.1f}"),
    Column("max_dev_vs_ref", fmt="{:>10.1e}"),
)
VECTOR_COLUMNS = (
    Column("problem", fmt="{:<8}"),
    Column("N", fmt="N={:<5}"),
    Column("median_us_total", fmt="{:>10.1f} µs total"),
    Column("median_us_per_env", fmt="{:>8.2f} µs/env "),
    Column("cheaper_than_single", fmt="({:.1f}x cheaper than a single-env step)"),
)


def run(cfg: BenchConfig | None = None) -> dict[str, Any]:
    """Run the benchmark's sections, print the tables and return the results."""
    cfg = cfg or BenchConfig()
    results: dict[str, Any] = {}
    if "shield" in cfg.sections:
        results.update(run_shield(cfg))
    if "throughput" in cfg.sections:
        results["throughput"] = run_throughput(cfg)
    if "fused" in cfg.sections:
        results["fused"] = run_fused(cfg)
    if "ray" in cfg.sections:
        results["ray"] = run_ray(cfg)
    if "tractor" in cfg.sections:
        results["tractor"] = run_tractor(cfg)
    if cfg.json:
        write_json(cfg.json, results, indent=2, default=float)
    return results


def run_shield(cfg: BenchConfig) -> dict[str, Any]:
    """The shield step against the cvxpy reference, the QP backends, the vector shield per env."""
    steps = 60 if cfg.quick else cfg.steps
    rng = np.random.default_rng(0)
    Xa, Pa, Ua, acc_model = acc_states(max(steps, 1024))
    Xt, Pt, Ut = ttr16_states(max(steps, 1024), rng)
    Xs, Ps, Us, susp_model = env_states("safe_envs/ActiveSuspension-v2", max(steps, 1024))
    Xq, Pq, Uq, quad_model = env_states("safe_envs/QuadrotorVIO-v2", max(steps, 1024))
    results: dict[str, Any] = {
        "single": [
            bench_problem("acc", acc_model, Xa, Pa, Ua, steps),
            bench_problem("suspension", susp_model, Xs, Ps, Us, steps),
            bench_problem("quadrotor", quad_model, Xq, Pq, Uq, steps),
            bench_problem("ttr16", ttr16_model(), Xt, Pt, Ut, steps),
            bench_problem("ttr26", ttr26_model(), Xt, Pt, Ut / ttr16_model().u_high, steps),
        ],
        "vector": bench_vector("acc", acc_model, Xa, Pa, Ua, use_env=True)
        + bench_vector("ttr16", ttr16_model(), Xt, Pt, Ut, sizes=(1, 64) if cfg.quick else (1, 64, 1024)),
        "backend": acc_model.codegen,
    }
    print(f"constraint functions: {results['backend']} backend\n")
    print(format_table(results["single"], SINGLE_COLUMNS))
    print("\nQP backends alone on the same problems (median / p90 µs, max |u - cvxpy|):")
    solver_rows = [
        {"problem": r["problem"], "solver": name, **sv}
        for r in results["single"]
        for name, sv in r["solvers"].items()
    ]
    if solver_rows:
        print(format_table(solver_rows, SOLVER_COLUMNS, header=False, indent="  "))
    print("\nvector shield, cost per env:")
    single = {r["problem"]: r["shield_step_median_us"] for r in results["single"]}
    for r in results["vector"]:
        r["cheaper_than_single"] = single[r["problem"]] / r["median_us_per_env"]
    print(format_table(results["vector"], VECTOR_COLUMNS, header=False, indent="  "))
    return results


def run_throughput(cfg: BenchConfig) -> dict[str, Any]:
    """The single-step and vector throughput tables (:mod:`safe_envs.tools.throughput`)."""
    single = throughput.single_step_table(
        cfg.envs, steps=100 if cfg.quick else 2000, repeats=2 if cfg.quick else cfg.step_repeats
    )
    vector = throughput.vector_table(
        cfg.envs,
        (16,) if cfg.quick else cfg.num_envs,
        steps=2 if cfg.quick else 30,
        sync_steps=1 if cfg.quick else 5,
        warmup=1 if cfg.quick else 2,
        progress=lambda line: print(line, flush=True),
        sync_max_envs=cfg.sync_max_envs,
    )
    throughput.print_tables(single, vector)
    twin = twin_step_cpu(steps=100 if cfg.quick else 2000, repeats=2 if cfg.quick else cfg.step_repeats)
    print(
        f"\n{twin['env']} step, CPU time: {twin['us']:.1f} µs, {twin['reference']} {twin['reference_us']:.1f} µs: "
        f"{twin['ratio']:.2f}x"
    )
    memory = acc_state_memory(16 if cfg.quick else max(cfg.num_envs))
    print(
        "batched ACC-v2 state, bytes per sub-env: "
        + ", ".join(f"{r['lead_profile']} lead {r['bytes_per_env']:.0f} (N={r['N']})" for r in memory)
    )
    return {"single": single, "vector": vector, "twin_step": twin, "acc_state_memory": memory}


ACC_TWIN = "safe_envs/ACCShielded-v2"
"""The shielded ACC twin (``RecordSafetyStatistics(CBFShield(ACC-v2))``) timed against Pendulum-v1."""


def acc_state_memory(num_envs: int = 4096) -> list[dict[str, Any]]:
    """Bytes per sub-env of the batched ACC-v2's arrays (its :class:`~safe_envs.acc.ACCState` and the
    template's counters, :attr:`~safe_envs.acc.vector.ACCVectorEnv.state_nbytes_per_env`) after a
    seeded reset, for the constant and the random lead."""
    from safe_envs.acc.vector import ACCVectorEnv

    rows = []
    for lead in ("constant", "random"):
        env = ACCVectorEnv(num_envs, lead_profile=lead)
        env.reset(seed=list(range(num_envs)))
        rows.append({"lead_profile": lead, "N": num_envs, "bytes_per_env": env.state_nbytes_per_env})
        env.close()
    return rows


def step_times_cpu(
    envs: dict[str, Any], steps: int = 2000, repeats: int = 7, seed: int = 100000
) -> dict[str, float]:
    """Median CPU µs per step of each env of ``envs`` (name → env) in this process: each reset with ``seed``
    and stepped with one fixed action sampled from its action space (reset inside a block when an episode
    ends), blocks of ``steps`` steps alternating env by env for ``repeats`` rounds after a warm-up round,
    medians of :func:`time.process_time` per block. The envs are closed at the end."""
    import gc
    import statistics

    actions = {}
    for name, env in envs.items():
        env.reset(seed=seed)
        env.action_space.seed(seed)
        actions[name] = env.action_space.sample()
    times: dict[str, list[float]] = {name: [] for name in envs}
    try:
        for r in range(repeats + 1):
            for name, env in envs.items():
                gc.collect()
                step, reset, action = env.step, env.reset, actions[name]
                t0 = time.process_time()
                for _ in range(steps):
                    _, _, terminated, truncated, _ = step(action)
                    if terminated or truncated:
                        reset()
                if r:
                    times[name].append((time.process_time() - t0) / steps * 1e6)
    finally:
        for env in envs.values():
            env.close()
    return {name: statistics.median(t) for name, t in times.items()}


def twin_step_cpu(
    env_id: str = ACC_TWIN, steps: int = 2000, repeats: int = 7, seed: int = 100000
) -> dict[str, Any]:
    """CPU µs per step of ``gym.make(env_id)`` and of ``gym.make("Pendulum-v1")`` in this process
    (:func:`step_times_cpu`: alternating blocks, medians)."""
    us = step_times_cpu(
        {"reference": gym.make(throughput.REFERENCE), "env": gym.make(env_id)}, steps, repeats, seed
    )
    return {
        "env": env_id,
        "reference": throughput.REFERENCE,
        "reference_us": us["reference"],
        "us": us["env"],
        "ratio": us["env"] / us["reference"],
    }


TIMING_KEYS = ("t", "mean_solve_time_s")
"""Episode-record entries that are wall-clock measurements (they differ between any two runs)."""


def compare_backends(
    envs: Sequence[str],
    policies: Sequence[str],
    seeds: Sequence[int],
    *,
    num_cpus: int = 2,
    chunk_size: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Wall time of one grid (``envs × policies × shield off/on × seeds``) run serially in this process
    and as Ray tasks on a local instance of ``num_cpus`` CPUs started here, and whether the episode
    records agree (all entries but :data:`TIMING_KEYS`). Ray must not be initialised already.

    Returns ``episodes``, ``serial_s``, ``ray_s`` (the grid on the started instance), ``ray_init_s``
    (the start-up: ``ray.init`` and :func:`~safe_envs.evaluation.distributed.warm_up`, the workers' start and first import of
    :mod:`safe_envs`, paid once per instance, not per grid), ``speedup`` (``serial_s / ray_s``),
    ``speedup_with_init`` (``serial_s / (ray_s + ray_init_s)``) and ``identical``.
    """
    from safe_envs.evaluation.distributed import import_ray, init_ray, warm_up
    from safe_envs.evaluation.runner import run_grid

    ray = import_ray()
    if ray.is_initialized():
        raise ValueError("compare_backends starts its own local Ray instance: call ray.shutdown() first")
    grid: dict[str, Any] = dict(
        envs=list(envs), policies=list(policies), shields=("off", "on"), seeds=list(seeds), progress=False
    )
    t0 = time.perf_counter()
    serial = run_grid(**grid, env_kwargs=env_kwargs)
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    init_ray(ray, None, num_cpus)
    warm_up(ray, num_cpus)
    t_init = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        dist = run_grid(**grid, env_kwargs=env_kwargs, executor="ray", chunk_size=chunk_size)
        t_ray = time.perf_counter() - t0
    finally:
        ray.shutdown()

    def strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]

    return {
        "episodes": len(serial.rows),
        "num_cpus": num_cpus,
        "serial_s": t_serial,
        "ray_s": t_ray,
        "ray_init_s": t_init,
        "speedup": t_serial / t_ray,
        "speedup_with_init": t_serial / (t_ray + t_init),
        "identical": strip(serial.rows) == strip(dist.rows),
    }


#: :func:`compare_backends` under the word for serial/Ray (``executor``; "backend" names the QP solver).
compare_executors = compare_backends


def bench_fused(n: int = 4096, steps: int = 50, rounds: int = 7, seed: int = 0) -> dict[str, Any]:
    """Env-steps/s (CPU time) of the batched shielded ACC step, the fused compiled reference and
    Gymnasium's ``CartPoleVectorEnv`` at ``N = n``, timed in blocks of ``steps`` steps, interleaved over
    ``rounds`` rounds after a warm-up block each; medians and the ratios of the medians (module
    docstring). ``ImportError`` without numba."""
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    from safe_envs.acc.fused import ReferenceConstants, reference_step
    from safe_envs.acc.vector import ACCVectorEnv

    for name, value in (("n", n), ("steps", steps), ("rounds", rounds)):
        check_positive_int(name, value)
    rng = np.random.default_rng(seed)
    base = ACCVectorEnv(num_envs=n, randomize_start=True, nominal_info=False)
    ours = VectorCBFShield(base)
    _, infos = ours.reset(seed=seed)
    consts = ReferenceConstants.from_env(base.single).vector
    x = np.array(infos["state_estimate"], dtype=np.float64)
    v_lead = np.array(infos["safety_params"][:, 0], dtype=np.float64)
    a_lead = np.zeros(n)  # the constant lead
    out = (np.empty(n), np.empty((n, 2)), np.empty(n))
    cart = CartPoleVectorEnv(num_envs=n)
    cart.reset(seed=seed)
    low, high = base.single_action_space.low[0], base.single_action_space.high[0]

    def run_ours() -> None:
        acts = rng.uniform(low, high, (steps, n, 1)).astype(np.float32)
        t0 = time.process_time()
        for k in range(steps):
            ours.step(acts[k])
        times["ours"].append(time.process_time() - t0)

    def run_reference() -> None:
        acts = rng.uniform(low, high, (steps, n)).astype(np.float32).astype(np.float64)
        t0 = time.process_time()
        for k in range(steps):
            reference_step(consts, x, v_lead, a_lead, acts[k], out)
        times["reference"].append(time.process_time() - t0)

    def run_cartpole() -> None:
        acts = rng.integers(0, 2, (steps, n))
        t0 = time.process_time()
        for k in range(steps):
            cart.step(acts[k])
        times["cartpole"].append(time.process_time() - t0)

    times: dict[str, list[float]] = {"ours": [], "reference": [], "cartpole": []}
    for fn in (run_ours, run_reference, run_cartpole):  # warm-up: compile, caches
        fn()
    times = {key: [] for key in times}
    for _ in range(rounds):
        for fn in (run_ours, run_reference, run_cartpole):
            fn()
    ours.close()
    cart.close()
    rate = {key: n * steps / float(np.median(t)) for key, t in times.items()}
    return {
        "N": n,
        "steps": steps,
        "rounds": rounds,
        "seed": seed,
        "ours": rate["ours"],
        "reference": rate["reference"],
        "cartpole": rate["cartpole"],
        "ours_over_reference": rate["ours"] / rate["reference"],
        "ours_over_cartpole": rate["ours"] / rate["cartpole"],
    }


def run_fused(cfg: BenchConfig) -> dict[str, Any] | None:
    """The fused-step comparison (:func:`bench_fused`), printed; ``None`` (with a note) without numba."""
    from safe_envs.acc.fused import HAVE_NUMBA

    if not HAVE_NUMBA:
        print("\nfused step: numba not installed, section skipped (pip install 'safe-envs[fast]')")
        return None
    n = 16 if cfg.quick else cfg.fused_envs
    r = bench_fused(
        n, 2 if cfg.quick else cfg.fused_steps, 2 if cfg.quick else cfg.fused_rounds, cfg.fused_seed
    )
    print(
        f"\nbatched shielded ACC step, N = {r['N']} (CPU time, medians of {r['rounds']} interleaved blocks of "
        f"{r['steps']} steps):\n"
        f"  ours (VectorCBFShield on ACCVectorEnv)       {r['ours']:>14,.0f} env-steps/s\n"
        f"  fused compiled reference (numba, same math) {r['reference']:>14,.0f} env-steps/s\n"
        f"  Gymnasium CartPoleVectorEnv                 {r['cartpole']:>14,.0f} env-steps/s\n"
        f"  ours / reference {r['ours_over_reference']:.1%}, ours / CartPoleVectorEnv "
        f"{r['ours_over_cartpole']:.2f}x"
    )
    return r


def run_ray(cfg: BenchConfig) -> dict[str, Any] | None:
    """Serial vs Ray wall time of an ACC-v2 grid; ``None`` (with a note) without the ``ray`` extra."""
    try:
        import ray  # noqa: F401
    except ImportError:
        print("\nRay: not installed, section skipped (pip install 'safe-envs[ray]')")
        return None
    seeds = range(100000, 100000 + (1 if cfg.quick else cfg.ray_seeds))
    kwargs = {"safe_envs/ACC-v2": {"duration_s": 1.0}} if cfg.quick else None
    r = compare_backends(
        ["safe_envs/ACC-v2"],
        ["nominal", "max"],
        seeds,
        num_cpus=cfg.ray_cpus,
        env_kwargs=kwargs["safe_envs/ACC-v2"] if kwargs else None,
    )
    print(
        f"\nRay evaluation backend, {r['episodes']} ACC-v2 episodes (nominal/max × shield off/on, seeds "
        f"100000…), local instance of {r['num_cpus']} CPUs:\n"
        f"  serial {r['serial_s']:.2f} s, ray {r['ray_s']:.2f} s (+ {r['ray_init_s']:.2f} s start-up: ray.init, "
        f"workers importing safe_envs): speed-up {r['speedup']:.2f}x ({r['speedup_with_init']:.2f}x with the "
        f"start-up); identical rows: "
        f"{r['identical']}"
    )
    return r


TRACTOR_ID = "safe_envs/TractorTrailerTurn-v2"
TRACTOR_TARGET = 100_000.0
"""env-steps/s the batched tractor-trailer (Turn, N = 1024, nominal off) is to reach (CPU time)."""


def bench_tractor(
    n: int = 1024, steps: int = 30, warmup: int = 3, seed: int = 100000
) -> list[dict[str, Any]]:
    """The natively batched tractor-trailer (``TractorTrailerTurn-v2``, ``n`` rigs, random actions, bare):
    env-steps/s by wall clock and by this process's CPU time, without (``nominal_info=False``, what an RL
    agent runs) and with the nominal MPC in the infos. CPU time is the figure to compare across machines
    of different load (wall time counts the time other processes hold the cores)."""
    check_positive_int("steps", steps)
    rows = []
    for nominal in (False, True):
        env = throughput.make_vector(TRACTOR_ID, n, True, False, nominal_info=nominal)
        rng = np.random.default_rng(seed)
        space = env.single_action_space
        assert isinstance(space, gym.spaces.Box)  # the tractor-trailer's actions
        actions = rng.uniform(space.low, space.high, (warmup + steps, n, *space.shape)).astype(space.dtype)
        env.reset(seed=seed)
        for k in range(warmup):
            env.step(actions[k])
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(warmup, warmup + steps):
            env.step(actions[k])
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        env.close()
        rows.append(
            {
                "env": TRACTOR_ID.removeprefix("safe_envs/"),
                "N": n,
                "nominal_info": nominal,
                "steps": steps,
                "wall_steps_per_s": n * steps / wall,
                "cpu_steps_per_s": n * steps / cpu,
                "ms_per_step_cpu": 1e3 * cpu / steps,
                "target_steps_per_s": TRACTOR_TARGET if not nominal else None,
            }
        )
    return rows


TRACTOR_COLUMNS = (
    Column("env", "env", "{:<22}"),
    Column("N", "N", "{:>5}"),
    Column("nominal_info", "nominal", "{!s:>7}"),
    Column("cpu_steps_per_s", "CPU env-steps/s", "{:>15,.0f}"),
    Column("wall_steps_per_s", "wall env-steps/s", "{:>16,.0f}"),
    Column("ms_per_step_cpu", "CPU ms/step", "{:>11.2f}"),
)


def run_tractor(cfg: BenchConfig) -> list[dict[str, Any]]:
    """The batched tractor-trailer rows (:func:`bench_tractor`), N = 1024 (16 with ``--quick``)."""
    rows = bench_tractor(
        16 if cfg.quick else 1024, steps=2 if cfg.quick else 30, warmup=1 if cfg.quick else 3
    )
    print(
        "\nbatched tractor-trailer, random actions, bare (target: >= 100,000 CPU env-steps/s, nominal off):"
    )
    print(format_table(rows, TRACTOR_COLUMNS, indent="  "))
    return rows
