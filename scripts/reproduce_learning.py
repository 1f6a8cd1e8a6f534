"""Learning shields under model mismatch (T ch. 5): nominal, robust, GP-SOCP and oracle shields.

One command::

    python -m scripts.reproduce_learning --out results/learning --first-seed 0 --episodes 100

Per setting — ``ACC-v2`` with the plant's mass ×1.3 and friction ×3 against the nominal model
(constant lead, seeded random start), and ``ActiveSuspension-v2`` with the sprung mass +30 % (seeded
ISO 8608 road) — it

1. collects ``--data-episodes`` episodes on data seeds (``first_seed + 10**6 + k``, disjoint from the
   evaluation seeds ``first_seed … first_seed + episodes − 1``): the first under the nominal CBF-QP,
   the next under the GP shield fitted on the data so far (collect → fit → shield → collect more),
   cycling through the policies;
2. evaluates every method of :data:`METHODS` with every policy (``nominal``: the env's controller,
   ``max``: the largest action, ``random``: uniform, seeded) on the evaluation seeds, the GP frozen;
3. writes ``summary.json`` (``{env: {method: {episodes, violating_episodes, violation_steps, min_h,
   mean_intervention, relaxed_steps, mean_solve_time_s, mean_excess_intervention, by_policy: {...}}}}``;
   ``mean_excess_intervention``: mean ``‖u − u_oracle‖`` against the oracle's action for the same request
   at the same state), ``learning_curve.json``
   and figures: ``<env>_h.png`` (h(t) of each method on one episode), ``<env>_curve.png`` (violating
   episodes vs number of data episodes) and ``<env>_residual.png`` (the GP's mean ± βσ of the residual
   against the true residual along a trajectory; the true residual uses the plant's parameters and
   serves only this figure).

On ACC the oracle and the robust vertex models carry the env's sampled-data margin, as the env's own
model (wrapped by the nominal and learned shields) does, so every method defends the same margin. The
learned models' residual targets are measured against the env's model *without* the margin
(``Setting.target_kwargs``: ``sampled_data=False``), so they learn the plant's mismatch and not ``μ``;
``--no-margin-free-targets`` measures them against the shield's own model (as up to 0.3.0). The learned
methods' rows carry ``coverage`` (the fraction of their evaluation steps where the true residual target
lay above ``μ − βσ`` at the applied input, :func:`shields.learning.calibration.coverage`), with
``--holdout`` the fit's held-out ``calibration``, with ``--conformal`` the split-conformal ``β``.
Nothing is tuned on the evaluation seeds. Methods are a table name → factory; the block marked
"other learned models" is where further methods (matrix-variate GP, switching multi-output GP) go.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from safe_envs import evaluation
from safe_envs.acc.model import acc_safety_model
from safe_envs.acc.params import ACCParams
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_json
from safe_envs.evaluation.plots import pyplot
from safe_envs.evaluation.policies import Policy, make_policy
from safe_envs.suspension.model import SuspensionParams, suspension_safety_model
from shields import CBFShield, RecordSafetyStatistics, SafetyModel, ShieldCore
from shields.learning import AffineGP, GPCBFShield, ResidualRecorder, RobustCBFShield, vertex_models
from shields.learning.mvgp import MVGPPredictor

DATA_SEED_OFFSET = 10**6


@dataclass(frozen=True)
class Args:
    out: str = option("results/learning", "output directory")
    first_seed: int = option(0, "first evaluation seed")
    episodes: int = option(100, "evaluation episodes per method and policy")
    data_episodes: int = option(5, "data episodes per setting")
    curve_episodes: int = option(10, "evaluation episodes per point of the learning curve (max policy)")
    settings: str = option("acc,suspension", "comma-separated settings")
    methods: str = option("nominal,robust,gp_socp,oracle", "comma-separated methods of METHODS")
    policies: str = option("nominal,max,random", "comma-separated policies")
    beta: float = option(2.326, "GP shield multiplier (Gaussian, delta = 0.01)")
    max_points: int = option(200, "GP data cap per barrier")
    figures: bool = option(True, "save the figures")
    bench: bool = option(False, "only time the shield step (GP prediction, cone build, solve) and exit")
    duration_s: float = option(0.0, "episode length override, s (0: the setting's)")
    margin_free_targets: bool = option(
        True,
        "residual targets against the env's model without its sampled-data margin (the shield adds it back)",
        off="residual targets against the shield's own model, margin included (as up to 0.3.0)",
    )
    holdout: float = option(
        0.0, "fraction of the data episodes held out at every GP fit (0: none) for the held-out coverage"
    )
    conformal: bool = option(
        False, "set the learned shields' beta to the split-conformal one (needs --holdout)"
    )
    delta: float = option(0.01, "risk delta of the held-out coverage and of the conformal beta")

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.data_episodes < 1 or self.curve_episodes < 0:
            raise ValueError("--episodes and --data-episodes must be >= 1, --curve-episodes >= 0")
        if not 0.0 <= self.holdout < 1.0:
            raise ValueError(f"--holdout must be in [0, 1), got {self.holdout!r}")
        if self.conformal and not self.holdout:
            raise ValueError("--conformal needs held-out data: give --holdout, e.g. 0.2")


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Setting:
    """One mismatch setting: the env (plant ≠ model), the oracle and vertex models, GP features."""

    env_id: str
    env_kwargs: dict[str, Any]
    oracle: Callable[[gym.Env], SafetyModel]
    vertices: Callable[[gym.Env], list[SafetyModel]]
    features: Callable[[np.ndarray, Any], np.ndarray]
    kernels: tuple[str, ...]
    notes: str = ""
    #: env kwargs whose safety model the residual targets are measured against (``--margin-free-targets``):
    #: the env's model without its sampled-data margin, so the GP learns the plant's mismatch and not the
    #: margin (the learned shields wrap the env's own model, margin included, and add the residual to it)
    target_kwargs: dict[str, Any] = field(default_factory=dict)


def _acc_model(env: gym.Env, mass: float = 1.0, friction: float = 1.0) -> SafetyModel:
    """The ACC model with the mass and the resistance scaled, carrying the env's sampled-data margin.

    The margin ``μ`` (m/s, ``env.sampled_data_mu``, :func:`safe_envs.acc.sampled_data_margin`) is the
    one of the env's own shield model, so the oracle and the robust vertex models differ from the
    nominal, GP and MVGP shields (which wrap that model) in the dynamics only, not in the margin.
    """
    e = env.unwrapped
    P = e.params
    p = ACCParams(mass=P.mass * mass, f0=P.f0 * friction, f1=P.f1 * friction, f2=P.f2 * friction)
    sm = e.safety_model
    return acc_safety_model(
        p, sm.barrier_names, 5.0, (1.0, 1.0), e.action_scale, margin=float(e.sampled_data_mu)
    )


def _susp_model(env: gym.Env, mass: float = 1.0) -> SafetyModel:
    e = env.unwrapped
    P = e.params
    p = SuspensionParams(m_s=P.m_s * mass, z_max=P.z_max, u_max=P.u_max)
    gains = tuple(float(k) for k in e.safety_model.barriers[0].gains)
    return suspension_safety_model(p, gains, e.action_scale)


SETTINGS: dict[str, Setting] = {
    "acc": Setting(
        "safe_envs/ACC-v2",
        {"mass_scale": 1.3, "friction_scale": 3.0, "randomize_start": True},
        oracle=lambda env: _acc_model(env, 1.3, 3.0),
        # declared box: mass x[1, 1.5], friction x[1, 4]; psi is multilinear in (1/m, friction)
        vertices=lambda env: vertex_models(
            lambda mass, friction: _acc_model(env, mass, friction),
            {"mass": (1.0, 1.5), "friction": (1.0, 4.0)},
        ),
        features=lambda x, p: np.array([x[1], x[2], p[0]]),
        kernels=("rbf", "rbf"),
        target_kwargs={"sampled_data": False},
    ),
    "suspension": Setting(
        "safe_envs/ActiveSuspension-v2",
        # the HOCBF travel shield (T ch. 5's setting): the default backup-set shield predicts with the
        # exact linear model and has no residual of a relative-degree-r condition to learn
        {"sprung_mass_scale": 1.3, "road": "iso", "duration_s": 5.0, "travel_barrier": "hocbf"},
        oracle=lambda env: _susp_model(env, 1.3),
        # declared box: sprung mass ±30 %; psi is affine in 1/m_s
        vertices=lambda env: vertex_models(lambda mass: _susp_model(env, mass), {"mass": (0.7, 1.3)}),
        features=lambda x, p: np.array([x[0], x[1], x[3]]),
        kernels=("rbf", "constant"),  # the mass error's phi is constant in x
    ),
}


# ----------------------------------------------------------------------------- methods
@dataclass
class Learned:
    """What a setting has learned so far (the fitted residual model of each learned method)."""

    gp: AffineGP | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def predictor(self, key: str) -> Any:
        """The fitted model of ``key``: ``"gp"`` (the affine-kernel GP) or an entry of :attr:`extra`."""
        return self.gp if key == "gp" else self.extra.get(key)

    def beta(self, key: str, args: Args) -> float:
        """The multiplier of the shield on model ``key``: ``args.beta``, or with ``--conformal`` the
        split-conformal one of its last fit (:func:`shields.learning.calibration.conformal_beta`)."""
        pred = self.predictor(key)
        cal = getattr(pred, "calibration", None)
        if not args.conformal or cal is None:
            return args.beta
        if not np.isfinite(cal.conformal_beta):
            raise ValueError(
                f"{key}: {cal.n_held} held-out rows are too few for a conformal beta at delta={args.delta}"
            )
        return float(cal.conformal_beta)


def target_model(setting: Setting, args: Args) -> SafetyModel | None:
    """The model the residual targets are measured against (``None``: the shield's own, see
    :attr:`Setting.target_kwargs`)."""
    if not args.margin_free_targets or not setting.target_kwargs:
        return None
    return gym.make(setting.env_id, **{**setting.env_kwargs, **setting.target_kwargs}).unwrapped.safety_model


Factory = Callable[[gym.Env, Setting, Learned, Args], gym.Env]

METHODS: dict[str, Factory] = {
    "nominal": lambda env, s, learned, args: CBFShield(env),
    "robust": lambda env, s, learned, args: RobustCBFShield(env, s.vertices(env)),
    "gp_socp": lambda env, s, learned, args: GPCBFShield(env, learned.gp, beta=learned.beta("gp", args)),
    "oracle": lambda env, s, learned, args: CBFShield(env, safety_model=s.oracle(env)),
    # ---- other learned models (matrix-variate GP, switching multi-output GP): add one entry each here
    "mvgp": lambda env, s, learned, args: GPCBFShield(
        env, _mvgp(s, learned, args), beta=learned.beta("mvgp", args)
    ),
    "mvgp_margin": lambda env, s, learned, args: GPCBFShield(
        env, _mvgp(s, learned, args), beta=learned.beta("mvgp", args), margin=MVGP_MARGIN
    ),
    "mogp": lambda env, s, learned, args: _mogp(env, s, learned, args, learn=True),
    "layout_nominal": lambda env, s, learned, args: _mogp(env, s, learned, args, learn=False),
    "oracle_preview": lambda env, s, learned, args: CBFShield(
        gym.make(s.env_id, **{**s.env_kwargs, "shield_model": "oracle_preview"})
    ),
    # ---- end of other learned models
}


# ---- helpers of the other learned models ------------------------------------------------------------
def _no_model(what: str) -> Callable[[gym.Env], Any]:
    def fail(env: gym.Env) -> Any:
        raise ValueError(f"the switching setting has no {what}: compare with method oracle_preview")

    return fail


#: ACCSwitching-v1 with the dry model as the shield's nominal (the mismatch is the ice patch):
#: methods ``nominal``, ``oracle_preview`` (the map-aware true model), ``layout_nominal`` and ``mogp``.
SETTINGS["switching"] = Setting(
    "safe_envs/ACCSwitching-v1",
    {"shield_model": "dry"},
    oracle=_no_model("parameter oracle"),
    vertices=_no_model("parameter box"),
    features=lambda x, p: np.array([x[1], x[2], p[0]]),
    kernels=("rbf", "rbf"),
)

#: Robustness margin of ``mvgp_margin`` (action units, times ‖A_i‖ on each row, as ``CBFShield``'s
#: ``margin``): on ACC-v2 about 0.01–0.02 m/s on the condition, which keeps the steady state at the
#: boundary off the GP mean's interpolation error (the violation tolerance is 1e-9 m).
MVGP_MARGIN = 0.002

#: State features of the matrix-variate GP's kernel per env (None: the whole state).
MVGP_FEATURES: dict[str, tuple[int, ...] | None] = {"safe_envs/ACC-v2": (1,)}


def _policies(args: Args) -> list[str]:
    return [p for p in args.policies.split(",") if p]


def _mvgp(setting: Setting, learned: Learned, args: Args) -> MVGPPredictor:
    """The matrix-variate GP (Dhiman et al. 2021) of ``setting``, learned once by the protocol of
    :func:`learn` (same data seeds and policies; first episode under the nominal CBF-QP, then under
    the MVGP shield fitted on the data so far)."""
    pred = learned.extra.get("mvgp")
    if pred is not None:
        return pred
    episodes: list = []
    policies = _policies(args)
    tm = target_model(setting, args)
    for k in range(args.data_episodes):
        env = gym.make(setting.env_id, **setting.env_kwargs)
        shield = CBFShield(env) if pred is None else GPCBFShield(env, pred, beta=_fit_beta(pred, args))
        rec = ResidualRecorder(shield, safety_model=tm)
        rec.episodes = episodes
        run_episode(
            RecordSafetyStatistics(rec), policies[k % len(policies)], args.first_seed + DATA_SEED_OFFSET + k
        )
        new = MVGPPredictor(
            tm or env.unwrapped.safety_model,
            features=MVGP_FEATURES.get(setting.env_id),
            max_points=args.max_points,
        )
        if pred is not None:
            new.gp.hyperparameters = pred.gp.hyperparameters  # warm start
        _fit(new, rec.dataset(), args)
        pred = new
    learned.extra["mvgp"] = pred
    _report_fit("mvgp", pred)
    return pred


def _fit(pred: Any, data: Any, args: Args) -> None:
    """``pred.fit(data)``, with ``--holdout`` (whole data episodes held out where there are >= 2)."""
    n_ep = int(np.unique(data.episode).size)
    if args.holdout and n_ep >= 2:
        pred.fit(data, holdout=args.holdout, seed=args.first_seed + DATA_SEED_OFFSET, delta=args.delta)
    else:  # one data episode: nothing to hold out yet (a block split would hold out most of the boundary)
        pred.fit(data)


def _fit_beta(pred: Any, args: Args) -> float:
    """The multiplier of a data-collection shield on ``pred`` (conformal if asked and available)."""
    cal = getattr(pred, "calibration", None)
    if args.conformal and cal is not None and np.isfinite(cal.conformal_beta):
        return float(cal.conformal_beta)
    return args.beta


def _report_fit(name: str, pred: Any) -> None:
    cal = getattr(pred, "calibration", None)
    if cal is not None:
        print(f"  {name}: {cal.summary()}", flush=True)


def _mogp(env: gym.Env, setting: Setting, learned: Learned, args: Args, learn: bool) -> gym.Env:
    """The batch multi-output GP shield of T ch. 6 (:mod:`scripts.switching_gp`) on the switching
    setting, learned once (data seeds and policies as :func:`learn`, every episode under this shield
    fitted on the data so far); ``learn=False``: the same layout-aware filter without residuals."""
    from scripts.switching_gp import make_mogp_shield

    if setting.env_id != "safe_envs/ACCSwitching-v1":
        raise ValueError(f"mogp and layout_nominal run on the switching setting, not {setting.env_id}")
    cap = min(args.max_points, 150)
    if not learn:
        return make_mogp_shield(env, learn=False, beta=args.beta)
    if "mogp" not in learned.extra:
        shield = make_mogp_shield(
            gym.make(setting.env_id, **setting.env_kwargs), beta=args.beta, max_points=cap
        )
        policies = _policies(args)
        for k in range(args.data_episodes):
            seed = args.first_seed + DATA_SEED_OFFSET + k
            run_episode(RecordSafetyStatistics(shield), policies[k % len(policies)], seed)
            assert shield.predictor is not None
            shield.predictor.fit(shield.dataset())
        learned.extra["mogp"] = shield.predictor
    out = make_mogp_shield(env, beta=args.beta, predictor=learned.extra["mogp"])
    out.record = False
    return out


# ---- end of helpers of the other learned models ----------------------------------------------------


def make_gp(setting: Setting, env: gym.Env, args: Args) -> AffineGP:
    """A fresh affine-kernel GP for ``setting`` (one output per barrier)."""
    sm = env.unwrapped.safety_model
    return AffineGP(
        sm.n_barriers,
        sm.input_dim,
        features=setting.features,
        kernels=setting.kernels,
        max_points=args.max_points,
    )


# ----------------------------------------------------------------------------- episodes
RUN_POLICIES = ("nominal", "max", "random")
"""The policies of :func:`run_episode` (:mod:`safe_envs.evaluation.policies`)."""


class _Referenced:
    """A library policy that keeps the first info it acted on (the reset's) and, with a reference
    shield core, that core's action for the same request at the same state (before the step)."""

    def __init__(self, policy: Policy, reference: ShieldCore | None) -> None:
        self.policy, self.reference, self.name = policy, reference, policy.name
        self.first: dict[str, Any] | None = None
        self.u_ref: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)
        self.first = None

    def __call__(self, observation: Any, info: dict[str, Any]) -> np.ndarray:
        if self.first is None:
            self.first = info
        a = self.policy(observation, info)
        if self.reference is not None:
            x, p = info["state_estimate"], info.get("safety_params")
            self.u_ref = self.reference.filter_action(self.reference.validate_action(a), x, p)[0]
        return a


def run_episode(
    env: gym.Env, policy: str, seed: int, trace: bool = False, reference: ShieldCore | None = None
) -> dict[str, Any]:
    """One episode of a (recorded) shielded env; returns its safety statistics (and traces).

    ``policy``: ``nominal`` (the env's controller), ``max`` (the largest action) or ``random`` (uniform,
    seeded), run by :func:`safe_envs.evaluation.run_episode`. ``reference``: a shield core (the
    oracle's) whose action for the same request at the same state is compared with the applied one:
    ``excess_intervention`` is the mean ``‖u − u_oracle‖``, the part of the intervention that knowing
    the plant would have spared.
    """
    if policy not in RUN_POLICIES:
        raise ValueError(f"unknown policy {policy!r}; use nominal, max or random")
    model = getattr(env.unwrapped, "safety_model", None)
    watched = _Referenced(make_policy(policy, env.action_space, safety_model=model, env=env), reference)
    hs: list[float] = []
    xs: list[Any] = []
    us: list[Any] = []
    ps: list[Any] = []
    excess: list[float] = []
    last: dict[str, Any] = {}

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        if reference is not None:
            excess.append(float(np.linalg.norm(info["shield_applied"] - watched.u_ref)))
        if trace:
            hs.append(float(np.min(info["h"])))
            xs.append(info["state_estimate"])
            us.append(info["shield_applied"])
            ps.append(info.get("safety_params"))
        last["info"] = info

    evaluation.run_episode(env, watched, seed, on_step=on_step)
    out = dict(last["info"]["safety"])
    out["excess_intervention"] = float(np.mean(excess)) if excess else 0.0
    if trace:
        first = watched.first
        assert first is not None
        out["trace"] = {
            "h": np.array([np.min(first["h"]), *hs]),
            "x": np.array([first["state_estimate"], *xs]),
            "u": np.array(us),
            "p": [first.get("safety_params"), *ps],
        }
    return out


def aggregate(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """The summary fields over episodes."""
    return {
        "episodes": len(stats),
        "violating_episodes": int(sum(bool(s["violated"]) for s in stats)),
        "violation_steps": int(sum(int(s["violation_steps"]) for s in stats)),
        "min_h": float(min(s["min_h"] for s in stats)),
        "mean_intervention": float(np.mean([s["mean_correction"] for s in stats])),
        "relaxed_steps": int(sum(int(s["relaxed_steps"]) for s in stats)),
        "mean_solve_time_s": float(np.mean([s["mean_solve_time_s"] for s in stats])),
        "mean_excess_intervention": float(np.mean([s["excess_intervention"] for s in stats])),
    }


def learn(setting: Setting, args: Args, policies: list[str], curve: dict[str, list]) -> Learned:
    """Collect → fit → shield → collect more, over ``args.data_episodes`` data episodes."""
    learned = Learned()
    recorder: ResidualRecorder | None = None
    tm = target_model(setting, args)
    for k in range(args.data_episodes):
        env = gym.make(setting.env_id, **setting.env_kwargs)
        shield = (
            CBFShield(env)
            if learned.gp is None
            else GPCBFShield(env, learned.gp, beta=_fit_beta(learned.gp, args))
        )
        rec = ResidualRecorder(shield, safety_model=tm)
        if recorder is not None:
            rec.episodes = recorder.episodes
        recorder = rec
        seed = args.first_seed + DATA_SEED_OFFSET + k
        run_episode(RecordSafetyStatistics(rec), policies[k % len(policies)], seed)
        gp = make_gp(setting, env, args)
        if learned.gp is not None:
            gp.theta = list(learned.gp.theta)  # warm start
        _fit(gp, rec.dataset(), args)
        learned.gp = gp
        if args.curve_episodes:
            stats = [
                run_episode(
                    RecordSafetyStatistics(
                        GPCBFShield(
                            gym.make(setting.env_id, **setting.env_kwargs), gp, beta=_fit_beta(gp, args)
                        )
                    ),
                    "max",
                    args.first_seed + i,
                )
                for i in range(args.curve_episodes)
            ]
            curve["data_episodes"].append(k + 1)
            curve["violating_episodes"].append(sum(bool(s["violated"]) for s in stats))
    _report_fit("gp", learned.gp)
    return learned


# ----------------------------------------------------------------------------- figures
def residual_figure(path: Path, setting: Setting, learned: Learned, trace: dict, args: Args) -> None:
    """GP mean ± βσ of each barrier's residual against the true one along ``trace``."""
    plt = pyplot()
    env = gym.make(setting.env_id, **setting.env_kwargs)
    sm, om = env.unwrapped.safety_model, setting.oracle(env)
    X, U = trace["x"][:-1], trace["u"]
    P = np.array([p for p in trace["p"][:-1]]) if sm.param_dim else None
    cn, co = sm.constraints_batch(X, P), om.constraints_batch(X, P)
    true = (co.b - np.einsum("tkm,tm->tk", co.A, U)) - (cn.b - np.einsum("tkm,tm->tk", cn.A, U))
    assert learned.gp is not None
    mu = np.zeros_like(true)
    sd = np.zeros_like(true)
    for j in range(len(U)):
        mu[j], sd[j] = learned.gp.residual(X[j], None if P is None else P[j], U[j])
    t = np.arange(len(U)) * env.unwrapped.dt
    fig, axes = plt.subplots(sm.n_barriers, 1, figsize=(7, 2.4 * sm.n_barriers), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.fill_between(
            t, mu[:, i] - args.beta * sd[:, i], mu[:, i] + args.beta * sd[:, i], alpha=0.3, label="mean ± βσ"
        )
        ax.plot(t, mu[:, i], label="GP mean")
        ax.plot(t, true[:, i], "k--", label="true residual")
        ax.set_ylabel(sm.barrier_names[i])
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def h_figure(path: Path, traces: dict[str, dict], dt: float) -> None:
    """min_i h_i(t) of each method on one episode: the whole episode and a zoom on the boundary."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3))
    low = min(float(np.min(tr["h"])) for tr in traces.values()) if traces else 0.0
    for ax in axes:
        for name, tr in traces.items():
            ax.plot(np.arange(len(tr["h"])) * dt, tr["h"], label=name)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("t (s)")
    axes[0].set_ylabel("min h")
    scale = max(abs(low), 1e-3)
    axes[1].set_ylim(min(low, 0.0) - 0.2 * scale, 2.0 * scale)
    axes[1].set_title("near the boundary", fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curve_figure(path: Path, curve: dict[str, list], n: int) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(curve["data_episodes"], curve["violating_episodes"], "o-")
    ax.set_xlabel("data episodes")
    ax.set_ylabel(f"violating episodes of {n} (max policy)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- timing
def bench(out: Path, repeats: int = 2000) -> dict[str, dict[str, float]]:
    """Median time (µs) of the GP prediction, the cone build and the solve (with the feasibility margin)
    for ``m`` inputs, ``nb`` barriers and ``n`` data points per barrier, on synthetic data."""
    from shields.learning import ConeConstraint, ConicFilter, ResidualDataset, solve_cone_filter

    rng = np.random.default_rng(0)
    res: dict[str, dict[str, float]] = {}
    for m, nb, n in ((1, 1, 200), (1, 2, 200), (2, 2, 200), (3, 2, 200)):
        X, U = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, m))
        z = np.stack([np.sin(X[:, 0] + k) + U @ np.ones(m) for k in range(nb)], axis=1)
        ds = ResidualDataset(
            X,
            np.zeros((n, 0)),
            U,
            z,
            np.ones_like(z, bool),
            z,
            np.zeros(n, int),
            tuple(f"b{k}" for k in range(nb)),
            0.01,
        )
        gp = AffineGP(nb, m, max_points=n, fit_hyperparameters=False)
        gp.fit(ds)
        A, b = rng.normal(size=(nb, m)), rng.uniform(0.5, 1.0, nb)
        lo, hi, W, conic = -np.ones(m), np.ones(m), np.eye(m), ConicFilter()
        t = {"predict": [], "cones": [], "solve": []}
        for k in range(repeats):
            x, u_req = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, m)
            t0 = time.perf_counter()
            mean, L = gp.predict(x, None)
            t1 = time.perf_counter()
            a = np.hstack([b[:, None], -A]) + mean
            cones = [ConeConstraint.unchecked(a[i], L[i], 2.326, "") for i in range(nb)]
            t2 = time.perf_counter()
            solve_cone_filter(u_req, W, cones, lo, hi, solver=conic)
            t3 = time.perf_counter()
            if k >= 50:
                t["predict"].append(t1 - t0)
                t["cones"].append(t2 - t1)
                t["solve"].append(t3 - t2)
        row = {key: float(np.median(v) * 1e6) for key, v in t.items()}
        row["total"] = float(np.median(np.sum([t[k] for k in t], axis=0)) * 1e6)
        res[f"m={m},barriers={nb},n={n}"] = row
        print(f"m={m} barriers={nb} n={n}: " + ", ".join(f"{k} {v:.1f} us" for k, v in row.items()))
    write_json(out / "bench.json", res)
    return res


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=(__doc__ or "").split("\n\n")[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.bench:
        return bench(out)
    policies = [p for p in args.policies.split(",") if p]
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; known: {sorted(METHODS)}")
    summary: dict[str, dict] = {}
    curves: dict[str, dict] = {}
    for sname in [s for s in args.settings.split(",") if s]:
        setting = SETTINGS[sname]
        if args.duration_s > 0:
            setting = replace(setting, env_kwargs={**setting.env_kwargs, "duration_s": args.duration_s})
        env_name = setting.env_id.split("/")[-1]
        curve: dict[str, list] = {"data_episodes": [], "violating_episodes": []}
        t0 = time.perf_counter()
        learned = learn(setting, args, policies, curve)
        print(
            f"{env_name}: learned from {args.data_episodes} episodes in {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
        curves[env_name] = curve
        summary[env_name] = {}
        traces: dict[str, dict] = {}
        tm = target_model(setting, args)
        for m in methods:
            by_policy = {}
            key = LEARNED_KEY.get(m)
            for pol in policies:
                stats = []
                logged: list = []  # the evaluation episodes' residual data (learned methods)
                for i in range(args.episodes):
                    seed = args.first_seed + i
                    base = gym.make(setting.env_id, **setting.env_kwargs)
                    shielded = METHODS[m](base, setting, learned, args)
                    if key is not None:
                        shielded = ResidualRecorder(shielded, safety_model=tm)
                        shielded.episodes = logged
                    env = RecordSafetyStatistics(shielded)
                    ref = None if m == "oracle" else ShieldCore(setting.oracle(base), base.action_space)
                    want = i == 0 and pol == "max"
                    s = run_episode(env, pol, seed, trace=want, reference=ref)
                    if want:
                        traces[m] = s.pop("trace")
                    stats.append(s)
                by_policy[pol] = aggregate(stats)
                if key is not None:
                    by_policy[pol].update(eval_coverage(learned, key, logged, shielded, args))
            row = _combine(by_policy)
            row["by_policy"] = by_policy
            cal = getattr(learned.predictor(key), "calibration", None) if key else None
            if cal is not None:
                row["calibration"] = cal.as_dict()
            summary[env_name][m] = row
            print(
                f"  {m:10s} "
                + "  ".join(
                    f"{p}: {v['violating_episodes']}/{v['episodes']} viol, min h {v['min_h']:.3g}, interv "
                    f"{v['mean_intervention']:.4g}, excess {v['mean_excess_intervention']:.3g}, "
                    f"{1e3 * v['mean_solve_time_s']:.2f} ms"
                    + (
                        f", coverage {v['coverage']:.4f} (worst row {v['coverage_worst_row']:.4f}, "
                        f"beta {v['beta']:.3f})"
                        if "coverage" in v
                        else ""
                    )
                    for p, v in by_policy.items()
                ),
                flush=True,
            )
        if args.figures:
            dt = gym.make(setting.env_id, **setting.env_kwargs).unwrapped.dt
            h_figure(out / f"{env_name}_h.png", traces, dt)
            if curve["data_episodes"]:
                curve_figure(out / f"{env_name}_curve.png", curve, args.curve_episodes)
            if "gp_socp" in traces:
                residual_figure(out / f"{env_name}_residual.png", setting, learned, traces["gp_socp"], args)
    write_json(out / "summary.json", summary)
    write_json(out / "learning_curve.json", curves)
    return summary


#: the learned methods and the key of their residual model in :class:`Learned` (coverage column)
LEARNED_KEY = {"gp_socp": "gp", "mvgp": "mvgp", "mvgp_margin": "mvgp"}


def eval_coverage(learned: Learned, key: str, logged: list, rec: ResidualRecorder, args: Args) -> dict:
    """Coverage of the shield's bound ``Δ ≥ μ − βσ`` on the evaluation episodes (held out by
    construction: nothing of them was fitted), at the applied inputs and the β the shield used; targets
    against the same model as the fit's (:func:`target_model`)."""
    from shields.learning.calibration import coverage

    rec.episodes = logged
    data = rec.dataset()
    beta = learned.beta(key, args)
    c = coverage(learned.predictor(key), data, beta)
    return {
        "coverage": c.overall,
        "coverage_worst_row": c.worst,
        "coverage_per_row": c.as_dict()["per_row"],
        "coverage_rows": int(c.n.sum()),
        "beta": beta,
    }


def _combine(by_policy: dict[str, dict]) -> dict[str, Any]:
    """The summary fields over all policies (episode-weighted means; coverage weighted by its rows)."""
    rows = list(by_policy.values())
    n = sum(r["episodes"] for r in rows)
    extra: dict[str, Any] = {}
    if rows and all("coverage" in r for r in rows):
        nc = sum(r["coverage_rows"] for r in rows)
        extra = {
            "coverage": sum(r["coverage"] * r["coverage_rows"] for r in rows) / max(nc, 1),
            "coverage_worst_row": min(r["coverage_worst_row"] for r in rows),
            "coverage_rows": nc,
            "beta": rows[0]["beta"],
        }
    return extra | {
        "episodes": n,
        "violating_episodes": sum(r["violating_episodes"] for r in rows),
        "violation_steps": sum(r["violation_steps"] for r in rows),
        "min_h": min(r["min_h"] for r in rows),
        "mean_intervention": sum(r["mean_intervention"] * r["episodes"] for r in rows) / n,
        "relaxed_steps": sum(r["relaxed_steps"] for r in rows),
        "mean_solve_time_s": sum(r["mean_solve_time_s"] * r["episodes"] for r in rows) / n,
        "mean_excess_intervention": sum(r["mean_excess_intervention"] * r["episodes"] for r in rows) / n,
    }


if __name__ == "__main__":
    main()
