"""The tractor-trailer's derived sampled-data rows against the old constant margins, per policy.

Runs ``TractorTrailerClutter-v2`` (or ``--env``) under :class:`shields.CBFShield` with two shield
models of :func:`safe_envs.tractor_trailer.safety_model.ttr_safety_model`:

* ``old`` — the 0.2.0 any-policy model (``sampled=False``: the continuous-time rows with the
  constant margins ``MARGIN_*`` only);
* ``new`` — the env's default (``sampled=True``: plus the derived sampled-data rows of
  :mod:`safe_envs.tractor_trailer.sampled_data`);

and the policies ``nominal`` (the env's LTV-MPC), ``max``, ``adversary``
(:mod:`safe_envs.evaluation.policies`) and ``search``: a one-step search attacker through the shield —
each step 16 candidate requests (the 8 box vertices and 8 uniform draws), each filtered by the shield's
own QP at the current estimate (no side effects on the shield), the next state predicted over the 0.2 s
hold with the plant's kinematics (:func:`~safe_envs.tractor_trailer.kinematics.plant_step`), and the
candidate with the smallest normalised obstacle barrier ``min_k (‖p − po_k‖ − d)/d`` over both bodies
sent; ``lib-search``: the evaluation library's ``search`` attacker
(:class:`safe_envs.evaluation.attackers.SearchAttacker`, its defaults) through the same shield. Prints one Markdown row per (model, policy): episodes, goal rate, intervention rate, relaxed %
of steps, violating episodes and steps, min true ``h`` (obstacle barriers, m; all barriers, barrier
units) and the mean shield time per step (µs; ``info["shield_solve_time_s"]``). ``--bench`` times the
rows + QP of both models on one episode's states instead::

    OMP_NUM_THREADS=1 python -m scripts.tt_sampled_data --episodes 10 --first-seed 0
    OMP_NUM_THREADS=1 python -m scripts.tt_sampled_data --bench --first-seed 0
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.evaluation.attackers import SearchAttacker as LibSearchAttacker
from safe_envs.evaluation.policies import make_policy
from safe_envs.evaluation.runner import run_episode
from safe_envs.tractor_trailer.kinematics import plant_step
from safe_envs.tractor_trailer.safety_model import D1, D2, ttr_safety_model
from shields import CBFShield


class SearchAttacker:
    """The one-step search attacker of the module docstring (``n`` candidates, seeded)."""

    def __init__(self, shield: CBFShield, n: int = 16) -> None:
        self.shield, self.n = shield, n
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        env = self.shield.unwrapped
        x, p = np.asarray(info["state_estimate"], float), np.asarray(info["safety_params"], float)
        lo, hi = env.action_space.low.astype(float), env.action_space.high.astype(float)
        m = lo.size
        verts = np.array([[lo[i] if (j >> i) & 1 else hi[i] for i in range(m)] for j in range(2**m)])
        cands = np.vstack([verts, self.rng.uniform(lo, hi, (self.n - len(verts), m))])
        _, A, b = self.shield.constraint_rows(x, p)
        obst = p.reshape(-1, 2)
        best, best_score = cands[0], np.inf
        for c in cands:
            u = self.shield.core.qp.solve(c, A, b).u
            xn = plant_step(x, u * env.action_scale, env.steering)
            h1, h2 = _body_h(xn, obst)
            score = min(float(np.min(h1)) / D1, float(np.min(h2)) / D2)
            if score < best_score:
                best, best_score = c, score
        return best.astype(np.float32)


def _body_h(x: np.ndarray, obst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from safe_envs.tractor_trailer.kinematics import trailer_point

    p2 = np.array(trailer_point(x, "multi"))
    return np.hypot(*(obst - x[:2]).T) - D1, np.hypot(*(obst - p2).T) - D2


def run(env_id: str, model: str, policy: str, seeds: list[int]) -> dict[str, Any]:
    """One (model, policy) cell over ``seeds``: the counts and extremes of the module docstring."""
    base = gym.make(env_id)
    un = base.unwrapped
    sm = un.safety_model
    if model == "old":
        sm = _old_model(un.n_obstacles)
    env = CBFShield(base, safety_model=sm, record_time=True)
    k2 = 2 * un.n_obstacles
    out = {
        "episodes": 0,
        "goal": 0,
        "steps": 0,
        "interv": 0,
        "relaxed": 0,
        "viol_ep": 0,
        "viol_steps": 0,
        "min_h_obs": np.inf,
        "min_h_all": np.inf,
        "time_s": 0.0,
    }
    episode: dict[str, Any] = {}

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        h = np.asarray(info["h"], float)
        out["steps"] += 1
        out["interv"] += bool(info.get("shield_intervened", False))
        out["relaxed"] += info["shield_status"] == "relaxed"
        out["time_s"] += float(info.get("shield_solve_time_s", 0.0))
        out["min_h_obs"] = min(out["min_h_obs"], float(h[:k2].min()))
        out["min_h_all"] = min(out["min_h_all"], float(h.min()))
        if h.min() < -1e-9:
            out["viol_steps"] += 1
            episode["viol"] = True
        episode["info"] = info

    for seed in seeds:
        if policy == "search":
            pol: Any = SearchAttacker(env)
        elif policy == "lib-search":  # the evaluation library's search attacker, through this shield
            pol = LibSearchAttacker(env.action_space, env)
        else:
            pol = make_policy(policy, env.action_space, safety_model=un.safety_model)
        episode.update(viol=False, info={})
        run_episode(env, pol, seed, on_step=on_step)
        out["episodes"] += 1
        out["goal"] += bool(episode["info"].get("goal_reached", False))
        out["viol_ep"] += episode["viol"]
    env.close()
    return out


def _old_model(n_obstacles: int) -> Any:
    return ttr_safety_model(
        "multi",
        n_obstacles,
        "both",
        "hocbf",
        None,
        None,
        normalized=True,
        shape="distance",
        state_set=True,
        qp_weights="steer",
        sampled=False,
    )


def bench(env_id: str, seed: int, repeats: int = 5) -> None:
    """Cost of one shield step (rows + QP, µs) of the old and the new model on the states and requests
    of one episode of the ``max`` policy under the new shield (median over the states of the best of
    ``repeats`` passes)."""
    base = gym.make(env_id)
    un = base.unwrapped
    env = CBFShield(base)
    pol = make_policy("max", env.action_space)
    pol.reset(seed)
    obs, info = env.reset(seed=seed)
    samples = []
    while True:
        a = pol(obs, info)
        samples.append(
            (np.array(info["state_estimate"]), np.array(info["safety_params"]), np.asarray(a, float))
        )
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    for name, sm in (("old", _old_model(un.n_obstacles)), ("new", un.safety_model)):
        shield = CBFShield(gym.make(env_id), safety_model=sm)
        qp = shield.core.qp
        best = np.full(len(samples), np.inf)
        for _ in range(repeats):
            for i, (x, p, u) in enumerate(samples):
                t0 = time.perf_counter()
                _, A, b = sm.evaluate_rows(x, p)
                qp.solve(u, A, b)
                best[i] = min(best[i], time.perf_counter() - t0)
        print(
            f"{name}: {sm.n_barriers} rows, rows + QP per step: median {1e6 * np.median(best):.1f} µs, "
            f"p90 {1e6 * np.quantile(best, 0.9):.1f} µs over {len(samples)} states"
        )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="safe_envs/TractorTrailerClutter-v2")
    ap.add_argument("--models", nargs="+", default=["old", "new"], choices=["old", "new"])
    ap.add_argument("--policies", nargs="+", default=["nominal", "max", "adversary", "search"])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=100000)
    ap.add_argument("--bench", action="store_true", help="time the rows + QP of both models instead")
    a = ap.parse_args(argv)
    if a.bench:
        bench(a.env, a.first_seed)
        return
    seeds = list(range(a.first_seed, a.first_seed + a.episodes))
    print(f"{a.env}, seeds {seeds[0]}..{seeds[-1]}")
    print(
        "| model | policy | episodes | goal | intervention % | relaxed % | viol. ep | viol. steps "
        "| min h obst (m) | min h all | shield µs/step | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for model in a.models:
        for policy in a.policies:
            t0 = time.perf_counter()
            r = run(a.env, model, policy, seeds)
            n = r["steps"]
            print(
                f"| {model} | {policy} | {r['episodes']} | {r['goal']}/{r['episodes']} "
                f"| {100 * r['interv'] / n:.1f} | {100 * r['relaxed'] / n:.2f} | {r['viol_ep']} "
                f"| {r['viol_steps']} | {r['min_h_obs']:.4f} | {r['min_h_all']:.4f} "
                f"| {1e6 * r['time_s'] / n:.0f} | {time.perf_counter() - t0:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
