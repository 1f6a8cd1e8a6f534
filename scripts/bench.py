"""Shield speed benchmark: our per-step cost next to a cvxpy reference, in one run (issue 2).

Problems:

* ``acc`` — ACC-v0's safety model (1 input, barriers headway + braking), states from a shielded
  ``max``-policy episode so that the constraints are active;
* ``ttr16`` — a synthetic problem shaped like the multi-steering tractor-trailer: 8 states, 3 inputs,
  8 obstacles × (tractor barrier, relative degree 3 + trailer barrier, relative degree 2) = 16 rows,
  random states near the obstacles.

For each we time, over many steps, (i) ``CBFShield.filter_action`` — the whole shield step: input
checks, constraint construction from the state, QP, info — and (ii) the reference: a cvxpy problem built
once with ``Parameter`` s for ``A``, ``b`` and ``u_req`` and re-solved each step (the approach of the
thesis and of public CBF toolboxes). The reference is *given* our ``A, b`` (its constraint-construction
time is not counted), so the ratio favours the reference. Both actions must agree within 1e-6.

Also: the raw QP backends on the same problems (why ``daqp`` is the default), and the vector shield's
cost per env at N = 1, 64, 1024.

Run: ``safe-envs-bench`` (``--steps``, ``--quick``, ``--json PATH``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from functools import lru_cache

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from shields import Barrier, CBFShield, ControlAffineModel, QPFilter, SafetyModel, VectorCBFShield
from shields import symbolic as s
from shields.batch import solve_batch


@lru_cache(maxsize=1)
def ttr16_model() -> SafetyModel:
    """Synthetic MSTTR-shaped model (SPEC §4.1 kinematics, 8 obstacles as parameters)."""
    l1, l2 = 2.5, 5.5

    def f(x, p):
        v, a, th, psi, d1, d2 = x[2], x[3], x[4], x[5], x[6], x[7]
        return [
            v * s.cos(th),
            v * s.sin(th),
            a,
            0,
            v * s.tan(d1) / l1,
            v * s.tan(d1) / l1 - v * (s.tan(d2) * s.cos(psi) + s.sin(psi)) / l2,
            0,
            0,
        ]

    def g(x, p):
        G = [[0.0] * 3 for _ in range(8)]
        G[3][0], G[6][1], G[7][2] = 1.0, 1.0, 1.0
        return G

    model = ControlAffineModel(
        "ttr16", 8, 3, f, g, u_low=[-2.5, -1.5, -0.5], u_high=[2.5, 1.5, 0.5], param_dim=16
    )
    bars = []
    for k in range(8):

        def h1(x, p, k=k):
            return (x[0] - p[2 * k]) ** 2 + (x[1] - p[2 * k + 1]) ** 2 - 4.6**2

        def h2(x, p, k=k):
            x2 = x[0] - l2 * s.cos(x[4] - x[5])
            y2 = x[1] - l2 * s.sin(x[4] - x[5])
            return (x2 - p[2 * k]) ** 2 + (y2 - p[2 * k + 1]) ** 2 - 3.0**2

        bars += [Barrier(f"tractor_{k}", h1, [1, 2, 2]), Barrier(f"trailer_{k}", h2, [4, 4])]
    return SafetyModel(model, bars, name="ttr16")


class _StateEnv(gym.Env):
    """Minimal env carrying a safety model, so the real CBFShield code path is timed."""

    def __init__(self, model: SafetyModel):
        self.safety_model = model
        self.action_space = gym.spaces.Box(model.u_low, model.u_high, dtype=np.float64)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def reset(self, *, seed=None, options=None):
        return np.zeros(1, np.float32), {}

    def step(self, action):  # pragma: no cover - not used
        raise NotImplementedError


def ttr16_states(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X = np.zeros((n, 8))
    X[:, 2] = rng.uniform(1.0, 4.0, n)
    X[:, 3] = rng.uniform(-0.5, 0.5, n)
    X[:, 4] = rng.uniform(-np.pi, np.pi, n)
    X[:, 5] = rng.uniform(-0.5, 0.5, n)
    X[:, 6:] = rng.uniform(-0.5, 0.5, (n, 2))
    ang = rng.uniform(0, 2 * np.pi, (n, 8))
    rad = rng.uniform(9.0, 30.0, (n, 8))
    P = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=2).reshape(n, 16)
    U = rng.uniform([-2.5, -1.5, -0.5], [2.5, 1.5, 0.5], (n, 3)) * 1.5
    return X, P, U


def acc_states(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, gym.Env]:
    env = CBFShield(gym.make("safe_envs/ACC-v0", randomize_start=True))
    X, P = [], []
    seed = 0
    while len(X) < n:
        _, info = env.reset(seed=seed)
        seed += 1
        done = False
        while not done and len(X) < n:
            X.append(info["state_estimate"])
            P.append(info["safety_params"])
            _, _, term, trunc, info = env.step(np.array([1.0], np.float32))
            done = term or trunc
    U = np.ones((n, 1))
    return np.array(X), np.array(P), U, env.unwrapped


def _stats(times: list[float]) -> tuple[float, float]:
    arr = np.asarray(times) * 1e6
    return float(np.median(arr)), float(np.percentile(arr, 90))


def time_calls(fn: Callable[[int], object], n: int, repeats: int = 1) -> list[float]:
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn(i)
        out.append((time.perf_counter() - t0) / repeats)
    return out


def cvxpy_reference(m: int, k: int, lo, hi):
    import cvxpy as cp

    u = cp.Variable(m)
    A = cp.Parameter((k, m))
    b = cp.Parameter(k)
    ur = cp.Parameter(m)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(u - ur)), [A @ u <= b, u >= lo, u <= hi])
    # OSQP with solution polishing: exact on the active set (Clarabel's interior point stops ~5e-6
    # short of a bound here even at tight tolerances)

    def solve(Ai, bi, ui):
        A.value, b.value, ur.value = Ai, bi, ui
        prob.solve(solver="OSQP", eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=200_000)
        return None if u.value is None else np.asarray(u.value)

    return solve


def bench_problem(name: str, model: SafetyModel, X, P, U, steps: int) -> dict:
    env = CBFShield(_StateEnv(model))
    nb, m = model.n_barriers, model.input_dim
    lo, hi = env.filter.u_low, env.filter.u_high
    ref = cvxpy_reference(m, nb, lo, hi)

    def ours(i):
        env._info = {"state_estimate": X[i], "safety_params": P[i]}
        return env.filter_action(U[i])

    def build(i):
        return model.evaluate(X[i], P[i])

    rows = [model.constraints(X[i], P[i]) for i in range(steps)]

    def theirs(i):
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
    for solver in ("native", "daqp", "quadprog", "proxsuite", "qpsolvers:daqp"):
        try:
            flt = QPFilter(lo, hi, solver=solver)
        except (ImportError, ValueError):
            continue
        t = time_calls(lambda i, flt=flt: flt.solve(U[i], rows[i].A, rows[i].b), min(steps, 1000))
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
    name: str, model: SafetyModel, X, P, U, sizes=(1, 64, 1024), use_env: bool = False
) -> list[dict]:
    out = []
    flt = QPFilter(model.u_low, model.u_high)
    for n in sizes:
        idx = np.arange(n) % X.shape[0]
        Xn, Pn, Un = X[idx], P[idx], U[idx]
        if use_env:
            venv = VectorCBFShield(
                gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v0")] * n),
            )
            venv._infos = {"state_estimate": Xn, "safety_params": Pn}

            def call(_i, venv=venv, Un=Un):
                return venv.filter_actions(Un.astype(np.float32))
        else:

            def call(_i, Xn=Xn, Pn=Pn, Un=Un):
                c = model.constraints_batch(Xn, Pn)
                return solve_batch(flt, Un, c.A, c.b)

        reps = max(3, 3000 // n)
        call(0)
        t = time_calls(call, reps)
        med = float(np.median(t)) * 1e6
        out.append({"problem": name, "N": n, "median_us_total": med, "median_us_per_env": med / n})
    return out


def run(argv: list[str] | None = None) -> dict:
    """Run the benchmark, print the tables and return the results."""
    ap = argparse.ArgumentParser(description="CBF shield speed benchmark (ours vs cvxpy reference)")
    ap.add_argument("--steps", type=int, default=3000, help="timed shield steps per problem")
    ap.add_argument("--quick", action="store_true", help="few steps (smoke test)")
    ap.add_argument("--json", default=None, help="write results to this JSON file")
    args = ap.parse_args(argv)
    steps = 60 if args.quick else args.steps
    rng = np.random.default_rng(0)
    Xa, Pa, Ua, acc_env = acc_states(max(steps, 1024))
    Xt, Pt, Ut = ttr16_states(max(steps, 1024), rng)
    acc_model = acc_env.safety_model
    results = {
        "single": [
            bench_problem("acc", acc_model, Xa, Pa, Ua, steps),
            bench_problem("ttr16", ttr16_model(), Xt, Pt, Ut, steps),
        ],
        "vector": bench_vector("acc", acc_model, Xa, Pa, Ua, use_env=True)
        + bench_vector("ttr16", ttr16_model(), Xt, Pt, Ut, sizes=(1, 64) if args.quick else (1, 64, 1024)),
        "backend": acc_model.backend,
    }
    print(f"constraint functions: {results['backend']} backend\n")
    print(
        f"{'problem':<8} {'m':>2} {'rows':>4} {'shield med µs':>13} {'p90':>7} {'build µs':>8} "
        f"{'cvxpy med µs':>12} {'p90':>7} {'ratio':>6} {'max|Δu|':>9} {'active':>6}"
    )
    for r in results["single"]:
        print(
            f"{r['problem']:<8} {r['inputs']:>2} {r['barriers']:>4} {r['shield_step_median_us']:>13.1f} "
            f"{r['shield_step_p90_us']:>7.1f} {r['build_median_us']:>8.2f} {r['cvxpy_median_us']:>12.1f} "
            f"{r['cvxpy_p90_us']:>7.1f} {r['speedup']:>5.0f}x {r['max_abs_diff']:>9.1e} "
            f"{r['active_fraction']:>6.2f} (infeasible {r['infeasible_fraction']:.2f})"
        )
    print("\nQP backends alone on the same problems (median / p90 µs, max |u - cvxpy|):")
    for r in results["single"]:
        for name, sv in r["solvers"].items():
            print(
                f"  {r['problem']:<8} {name:<16} {sv['median_us']:>8.1f} {sv['p90_us']:>8.1f} "
                f"{sv['max_dev_vs_ref']:>10.1e}"
            )
    print("\nvector shield, cost per env:")
    single = {r["problem"]: r["shield_step_median_us"] for r in results["single"]}
    for r in results["vector"]:
        ratio = single[r["problem"]] / r["median_us_per_env"]
        r["cheaper_than_single"] = ratio
        print(
            f"  {r['problem']:<8} N={r['N']:<5} {r['median_us_total']:>10.1f} µs total "
            f"{r['median_us_per_env']:>8.2f} µs/env  ({ratio:.1f}x cheaper than a single-env step)"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2, default=float)
    return results


def main(argv: list[str] | None = None) -> None:
    """Console entry point (``safe-envs-bench``)."""
    run(argv)


if __name__ == "__main__":
    main()
