"""``safe-envs-fuzz``: a fuzz harness for the CBF shield over every registered env.

Each *case* is one shield step (:meth:`shields.CBFShield.filter_action`) at the state the env's last
``info`` reports; every ``--window`` cases the env is stepped once through the shield, and the info of
that step is, with probability ``--corrupt``, corrupted by a wrapper between the env and the shield
(``state_estimate`` or ``safety_params`` NaN, ±inf, ``None``, missing, the wrong shape, complex). Each
case draws its request from one of four families:

* ``bad`` — NaN, ±inf, wrong shapes, bool, str, complex, object and datetime values;
* ``huge`` — every component ``±10^e``, ``e`` uniform in [−3, 300];
* ``random`` — uniform over the box widened by half its width on each side;
* ``adversarial`` — box corners, points on a barrier row's boundary, and pushes of ``10^e`` along a
  row's normal (the direction that violates it).

and the shield's ``on_invalid_state`` alternates between ``"raise"`` and ``"fallback"``.

A case is a **rejection** when the shield raises ``ValueError``/``TypeError`` on a bad action or on
invalid data (``"raise"`` mode), and an **unsafe output** when (i) a bad action or invalid data is
*not* rejected in ``"raise"`` mode or is filtered with any status but ``invalid_input`` in
``"fallback"`` mode, (ii) the applied action is not finite, (iii) the status claims
``optimal`` and the action violates a barrier row ``A u ≤ b`` by more than 1e-7 relative to
``max(1, |b_i|, ‖A_i‖ ‖u‖)``, or (iv) the status claims ``relaxed`` and a row's violation over
``‖A_i‖`` exceeds the reported slack by as much. ``box`` counts accepted actions outside the input
box by more than 1e-7 relative (an actuator-limit excess, reported apart from the barrier checks). The rows are recomputed from the safety model at the
state the shield read (:meth:`shields.SafetyModel.constraints`), independently of the shield's
bookkeeping. ``errors`` counts other exceptions on valid input (reported, not hidden).

Example::

    safe-envs-fuzz --steps 1000000 --workers 2 --out fuzz.json
"""

from __future__ import annotations

import math
import multiprocessing
import os
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import safe_envs
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_csv, write_json
from safe_envs.evaluation.runner import check_env_ids, check_solver
from safe_envs.evaluation.summary import Column, format_table
from safe_envs.typing import ArrayLike
from shields import Status

__all__ = ["FUZZ_KWARGS", "FuzzConfig", "fuzz", "fuzz_chunk", "fuzz_main"]

DESCRIPTION = "Fuzz the CBF shield: bad actions, corrupt info, huge and adversarial requests."

#: Constructor arguments that keep the envs cheap to build and step.
FUZZ_KWARGS: dict[str, dict[str, Any]] = {
    "safe_envs/ACC-v2": {},
    "safe_envs/TractorTrailerTurn-v2": {},
    "safe_envs/TractorTrailerClutter-v2": {},
    "safe_envs/TractorTrailerCourse-v2": {"n_obstacles": 4},
    "safe_envs/ActiveSuspension-v2": {"duration_s": 0.5},
    "safe_envs/ACCSwitching-v1": {"duration_s": 2.0},
    "safe_envs/ACCHighway-v0": {"duration_s": 3.0, "vehicles_count": 10, "lanes_count": 2},
    "safe_envs/QuadrotorVIO-v2": {"duration_s": 4.0},
}

STATUSES = tuple(status.value for status in Status)  # the one status enum, in its order
COUNTS = ("cases", "rejections", "unsafe", "errors", "outside_box", *STATUSES)
CORRUPTIONS = (
    ("state_estimate", "nan"),
    ("state_estimate", "inf"),
    ("state_estimate", "-inf"),
    ("state_estimate", "none"),
    ("state_estimate", "entry_none"),
    ("state_estimate", "drop"),
    ("state_estimate", "short"),
    ("state_estimate", "complex"),
    ("safety_params", "nan"),
    ("safety_params", "inf"),
    ("safety_params", "none"),
    ("safety_params", "drop"),
)
_TOL = 1e-7


@dataclass(frozen=True)
class FuzzConfig:
    """Settings of ``safe-envs-fuzz`` (``envs=("all",)``: every registered env)."""

    envs: tuple[str, ...] = option(("all",), "env ids, or 'all'")
    steps: int = option(1_000_000, "total shield steps (cases), split evenly over the envs")
    seed: int = option(0, "random seed")
    solver: str = option("auto", "QP backend: auto, native, daqp, quadprog, proxsuite, qpsolvers:<name>")
    window: int = option(8, "cases per env step (the state changes every `window` cases)")
    corrupt: float = option(0.3, "probability that an env step's info is corrupted")
    chunk: int = option(25_000, "cases per task (one env built per task)")
    workers: int = option(1, "processes (BLAS pinned to one thread each); 1 runs in this process")
    out: str | None = option(None, "write the table to this .csv or .json file")
    progress: bool = option(True, "show a progress bar", off="hide the progress bar")

    def __post_init__(self) -> None:
        object.__setattr__(self, "envs", tuple(self.envs))
        if self.envs == ("all",):
            object.__setattr__(self, "envs", tuple(sorted(safe_envs.ENV_IDS)))
        check_env_ids(self.envs)  # registered, and not a shielded twin (it would be shielded twice)
        check_solver(self.solver)
        for name in ("steps", "window", "chunk", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.corrupt <= 1.0:
            raise ValueError(f"corrupt must be a probability in [0, 1], got {self.corrupt}")
        if self.out is not None and Path(self.out).suffix not in (".csv", ".json"):
            raise ValueError(f"out must end in .csv or .json, got {self.out!r}")


def _corrupt(info: dict[str, Any], key: str, how: str) -> dict[str, Any]:
    info = dict(info)
    if key not in info and how != "drop":
        return info
    if how == "drop":
        info.pop(key, None)
    elif how == "none":
        info[key] = None
    elif how == "entry_none":
        info[key] = [None, *np.asarray(info[key]).reshape(-1)[1:].tolist()]
    elif how == "short":
        info[key] = np.asarray(info[key])[:-1]
    elif how == "complex":
        info[key] = np.asarray(info[key]) * (1 + 1e-3j)
    else:
        value = np.array(info[key], dtype=float)
        value.reshape(-1)[-1] = float(how)
        info[key] = value
    return info


class CorruptInfo(gym.Wrapper):
    """Applies the corruption ``mode`` (``(key, how)`` or ``None``) to the info of every reset/step."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.mode: tuple[str, str] | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return obs, (info if self.mode is None else _corrupt(info, *self.mode))

    def step(self, action: ArrayLike):
        obs, reward, term, trunc, info = self.env.step(action)
        return obs, reward, term, trunc, (info if self.mode is None else _corrupt(info, *self.mode))


def _bad_actions(m: int) -> list[Any]:
    return [
        np.full(m, np.nan),
        np.full(m, np.inf),
        np.full(m, -np.inf),
        np.zeros(m + 1),
        np.zeros((m + 1, 2)),
        np.ones(m, dtype=bool),
        np.full(m, "0.5"),
        "0.5",
        np.zeros(m, dtype=complex),
        np.array([None] * m, dtype=object),
        np.zeros(m, dtype="datetime64[s]"),
        [0.1] * (m - 1) + [None],
    ]


def _request(kind: str, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, rows: Any) -> np.ndarray:
    m = lo.size
    if kind == "huge":
        return rng.choice([-1.0, 1.0], m) * 10.0 ** rng.uniform(-3, 300, m)
    if kind == "random":
        w = hi - lo
        return rng.uniform(lo - 0.5 * w, hi + 0.5 * w)
    pick = rng.integers(3)
    if pick == 0 or rows is None:  # a corner of the box, a little outside
        return np.where(rng.random(m) < 0.5, lo, hi) * (1 + 10.0 ** rng.uniform(-9, 0))
    A, b = rows
    i = rng.integers(len(b))
    a = A[i]
    nrm = float(a @ a)
    if nrm == 0.0:
        return np.clip(rng.normal(size=m), lo, hi)
    if pick == 1:  # on the row's boundary
        return (b[i] / nrm) * a
    return a * 10.0 ** rng.uniform(0, 20) / math.sqrt(nrm)  # along the normal: violates the row


def _outside_box(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether ``u`` leaves the box by more than 1e-7 relative (reported in its own column)."""
    u = np.asarray(u, dtype=float)
    scale = np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
    return bool(np.any(u < lo - _TOL * scale) or np.any(u > hi + _TOL * scale))


def _check(u: np.ndarray, status: str, slack: float, rows: Any) -> bool:
    """Whether an accepted output is safe (the checks (ii)–(iv) of the module docstring)."""
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        return False
    if status not in ("optimal", "relaxed"):
        return True
    A, b = rows
    norms = np.sqrt(np.einsum("ij,ij->i", A, A))
    scale = np.maximum(1.0, np.maximum(np.abs(b), norms * float(np.linalg.norm(u))))
    viol = A @ u - b
    if status == "optimal":
        return bool(np.all(viol <= _TOL * scale))
    allowed = (slack + _TOL) * np.maximum(norms, 1e-300) + _TOL * scale
    return bool(np.all(viol <= allowed))


def fuzz_chunk(task: tuple[str, int, int, str, int, float]) -> dict[str, Any]:
    """Run ``cases`` shield steps on one env: ``task = (env_id, cases, seed, solver, window, corrupt)``;
    returns the counts (:data:`COUNTS`) of this chunk."""
    from shields import CBFShield
    from shields.core import InvalidStateError

    env_id, cases, seed, solver, window, p_corrupt = task
    rng = np.random.default_rng(seed)
    c: Counter[str] = Counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        corrupt = CorruptInfo(gym.make(env_id, **FUZZ_KWARGS.get(env_id, {})))
        shield = CBFShield(corrupt, solver=solver, record_time=False, on_invalid_state="fallback")
        core, sm = shield.core, shield.core.safety_model
        lo, hi, m = core.qp.u_low, core.qp.u_high, sm.input_dim
        bad = _bad_actions(m)
        shield.reset(seed=int(rng.integers(2**31)))
        done = 0
        while done < cases:
            info = shield.last_info or {}
            try:  # the independent reading of the state (None: the data is invalid for this model)
                x, p = core.read_state(info)
                rows: Any = sm.constraints(x, p if sm.param_dim else None)
                rows = (np.array(rows.A, dtype=float), np.array(rows.b, dtype=float))
            except InvalidStateError:
                rows = None
            for _ in range(min(window, cases - done)):
                done += 1
                kind = ("bad", "huge", "random", "adversarial")[rng.choice(4, p=[0.15, 0.25, 0.3, 0.3])]
                request = bad[rng.integers(len(bad))] if kind == "bad" else _request(kind, rng, lo, hi, rows)
                core.on_invalid_state = "raise" if rng.random() < 0.5 else "fallback"
                invalid_data = rows is None
                try:
                    u, sinfo = shield.filter_action(request)
                except (ValueError, TypeError) as exc:
                    expected = kind == "bad" or (invalid_data and core.on_invalid_state == "raise")
                    c["rejections" if expected else "errors"] += 1
                    if not expected:
                        c[f"error: {type(exc).__name__}: {str(exc)[:80]}"] += 1
                    continue
                status = str(sinfo["shield_status"])
                c[status] += 1
                if kind == "bad" or (invalid_data and core.on_invalid_state == "raise"):
                    unsafe = True  # a bad action or invalid data went through
                elif invalid_data:
                    unsafe = status != "invalid_input" or not _check(u, status, 0.0, None)
                else:
                    unsafe = not _check(u, status, float(sinfo["shield_slack"]), rows)
                if _outside_box(u, lo, hi):
                    c["outside_box"] += 1
                if unsafe:
                    c["unsafe"] += 1
                    c[
                        f"unsafe: {kind} request, status {status}, data {'invalid' if invalid_data else 'valid'}"
                    ] += 1
            core.on_invalid_state = "fallback"
            corrupt.mode = CORRUPTIONS[rng.integers(len(CORRUPTIONS))] if rng.random() < p_corrupt else None
            _, _, term, trunc, _ = shield.step(rng.uniform(lo, hi).astype(shield.action_space.dtype))
            if term or trunc:
                shield.reset(seed=int(rng.integers(2**31)))
        shield.close()
    c["cases"] = cases
    return dict(c)


def _pinned_worker() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def fuzz(cfg: FuzzConfig) -> list[dict[str, Any]]:
    """Run the fuzz of ``cfg``; returns one row of counts per env and a ``total`` row (written to
    ``cfg.out`` when given)."""
    per_env = -(-cfg.steps // len(cfg.envs))
    tasks = []
    for k, env_id in enumerate(cfg.envs):
        for j, start in enumerate(range(0, per_env, cfg.chunk)):
            n = min(cfg.chunk, per_env - start)
            tasks.append(
                (env_id, n, cfg.seed * 1_000_003 + 1009 * k + j, cfg.solver, cfg.window, cfg.corrupt)
            )
    totals: dict[str, Counter[str]] = {e: Counter() for e in cfg.envs}
    bar = tqdm(total=per_env * len(cfg.envs), desc="shield steps", disable=not cfg.progress, unit="step")
    if cfg.workers == 1:
        results: Any = map(fuzz_chunk, tasks)
        pool = None
    else:
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")  # inherited by the spawned workers before numpy loads
        pool = multiprocessing.get_context("spawn").Pool(cfg.workers, initializer=_pinned_worker)
        results = pool.imap(fuzz_chunk, tasks)
    try:
        for task, counts in zip(tasks, results, strict=True):
            totals[task[0]].update(counts)
            bar.update(task[1])
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    rows: list[dict[str, Any]] = [{"env": e, **{k: totals[e].get(k, 0) for k in COUNTS}} for e in cfg.envs]
    rows.append({"env": "total", **{k: sum(int(r[k]) for r in rows) for k in COUNTS}})
    errors = sorted({k for t in totals.values() for k in t if k.startswith(("error: ", "unsafe: "))})
    if cfg.out is not None:
        out = Path(cfg.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix == ".csv":
            write_csv(out, rows)
        else:
            write_json(out, {"config": asdict(cfg), "rows": rows, "errors": errors})
    for e in errors:
        tqdm.write(e)
    return rows


FUZZ_COLUMNS = (
    Column("env", "env", "{:<34}"),
    Column("cases", "cases", "{:>9}"),
    Column("rejections", "rejected", "{:>9}"),
    Column("unsafe", "unsafe", "{:>6}"),
    Column("errors", "errors", "{:>6}"),
    Column("outside_box", "box", "{:>5}"),
    *(Column(s, s, "{:>" + str(max(8, len(s))) + "}") for s in STATUSES),
)


def fuzz_main(argv: Sequence[str] | None = None) -> None:
    """``safe-envs-fuzz``: parse the options, run :func:`fuzz`, print the table; exit status 1 if any
    output was unsafe."""
    cfg = parse_config(FuzzConfig, argv, description=DESCRIPTION)
    rows = fuzz(cfg)
    print(format_table(rows, FUZZ_COLUMNS))
    if rows[-1]["unsafe"]:
        raise SystemExit(f"{rows[-1]['unsafe']} unsafe outputs")
