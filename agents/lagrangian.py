"""PPO-Lagrangian: constrained RL without a shield, the standard baseline for RL under a shield.

The problem is the constrained MDP (Altman 1999)

    max_π J_r(π)  s.t.  J_c(π) ≤ d,     J_c(π) = E[Σ_t c_t] (the expected cost of an episode),

solved through its Lagrangian ``L(π, λ) = J_r(π) − λ (J_c(π) − d)``, ``λ ≥ 0``, by alternating a PPO step
on the policy and a projected gradient step on the multiplier — PPO-Lagrangian as in Ray, Achiam and
Amodei 2019 ("Benchmarking Safe Exploration in Deep Reinforcement Learning", OpenAI Safety Gym), the
formulation OmniSafe and Safety-Gymnasium benchmark:

* a **cost critic** ``V_c(s)`` (its own MLP, trained by regression on the cost returns) gives the cost
  advantages ``A_c`` by GAE(γ, λ_GAE) exactly as the reward critic gives ``A_r`` (with the same
  bootstrapping at time-limit truncations);
* the policy maximises PPO's clipped surrogate of the combined advantage
  ``A = (A_r − λ A_c) / (1 + λ)`` (the ``1 + λ`` keeps the step size independent of ``λ``, Ray et al.'s
  implementation; PPO's per-minibatch advantage normalisation then applies to ``A``);
* before each policy update the multiplier takes the step ``λ ← max(0, λ + η_λ (Ĵ_c − d))``, where
  ``Ĵ_c`` is the mean cost of the episodes that finished in the last rollout (the running estimate of the
  previous rollouts while none has finished yet).

The cost of a step is ``info[cost_key]`` (``info["cost"]``: every ``safe_envs`` env sets it to 1 on a step
whose true state violates a barrier). With ``cost_limit = 0`` the constraint asks for no violation at all;
a small positive limit (Ray et al. use 25 per 1000-step episode) lets ``λ`` settle.

Example:
    >>> import gymnasium as gym
    >>> from stable_baselines3.common.env_util import make_vec_env
    >>> import safe_envs  # noqa: F401
    >>> venv = make_vec_env("safe_envs/ACC-v2", n_envs=2, seed=0, env_kwargs={"nominal_info": False})
    >>> agent = PPOLagrangian("MlpPolicy", venv, cost_limit=0.0, n_steps=64, batch_size=64, seed=0)
    >>> agent = agent.learn(128)
    >>> agent.lagrange_multiplier >= 0.0
    True

Requires the ``rl`` extra (stable-baselines3, torch).
"""

from __future__ import annotations

import collections
from typing import Any, cast

import numpy as np

from agents.rl import import_sb3

import_sb3()  # a clear ImportError naming the extra when stable-baselines3 is missing

import torch as th  # noqa: E402
from gymnasium import spaces  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.buffers import RolloutBuffer  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, preprocess_obs  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv  # noqa: E402

__all__ = ["PPOLagrangian", "combined_advantages", "gae", "multiplier_step"]


def gae(
    costs: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation (Schulman et al. 2016) of a per-step signal over a rollout.

    Args:
        costs: ``(T, N)`` the signal (here the cost, already bootstrapped at truncations).
        values: ``(T, N)`` its critic's values at the rollout's observations.
        episode_starts: ``(T, N)`` whether step ``t`` began an episode (SB3's buffer convention).
        last_values: ``(N,)`` the critic at the observation after the last step.
        last_dones: ``(N,)`` whether that observation began a new episode.
        gamma, gae_lambda: discount and GAE parameter.

    Returns:
        ``(advantages, returns)``, both ``(T, N)``; ``returns = advantages + values`` (the critic's target).
    """
    T = costs.shape[0]
    adv = np.zeros_like(costs, dtype=np.float64)
    last = np.zeros(costs.shape[1])
    for t in reversed(range(T)):
        if t == T - 1:
            non_terminal = 1.0 - last_dones.astype(np.float64)
            next_values = last_values
        else:
            non_terminal = 1.0 - episode_starts[t + 1].astype(np.float64)
            next_values = values[t + 1]
        delta = costs[t] + gamma * next_values * non_terminal - values[t]
        last = delta + gamma * gae_lambda * non_terminal * last
        adv[t] = last
    return adv, adv + values


def combined_advantages(reward_adv: np.ndarray, cost_adv: np.ndarray, multiplier: float) -> np.ndarray:
    """``(A_r − λ A_c) / (1 + λ)``: the advantage the PPO step maximises (Ray et al. 2019)."""
    if multiplier < 0.0 or not np.isfinite(multiplier):
        raise ValueError(f"multiplier must be a finite number >= 0, got {multiplier!r}")
    return (reward_adv - multiplier * cost_adv) / (1.0 + multiplier)


def multiplier_step(multiplier: float, episode_cost: float, cost_limit: float, lr: float) -> float:
    """One projected gradient-ascent step of the Lagrange multiplier: ``max(0, λ + η (Ĵ_c − d))``."""
    return max(0.0, float(multiplier) + float(lr) * (float(episode_cost) - float(cost_limit)))


class _CostRecorder(BaseCallback):
    """Forwards every call to the user's callback and hands each step's locals to ``sink`` first (the
    rollout's costs, truncation bootstraps and finished-episode costs)."""

    def __init__(self, inner: BaseCallback, sink: Any) -> None:
        super().__init__()
        self.inner = inner
        self.sink = sink

    def on_rollout_start(self) -> None:
        self.inner.on_rollout_start()

    def on_rollout_end(self) -> None:
        self.inner.on_rollout_end()

    def update_locals(self, locals_: dict[str, Any]) -> None:
        self.locals = locals_
        self.inner.update_locals(locals_)

    def on_step(self) -> bool:
        self.sink(self.locals)
        return self.inner.on_step()

    def _on_step(self) -> bool:  # pragma: no cover - on_step is overridden
        return True


class PPOLagrangian(PPO):
    """PPO with a learned Lagrange multiplier and a cost critic (module docstring: the formulation).

    Args (besides :class:`stable_baselines3.PPO`'s):
        cost_limit: ``d``, the allowed expected cost per episode (``≥ 0``).
        lagrangian_lr: ``η_λ``, the multiplier's step size per rollout.
        initial_multiplier: ``λ`` at the start (``≥ 0``).
        cost_key: the info key of the per-step cost.
        cost_gamma: the cost's discount (default: ``gamma``).
        cost_vf_lr: the cost critic's Adam learning rate (default: the policy's ``learning_rate`` at 1).
        cost_net_arch: hidden layer sizes of the cost critic.

    Logged (SB3 logger): ``lagrangian/multiplier``, ``lagrangian/episode_cost`` (``Ĵ_c``),
    ``lagrangian/cost_value_loss``.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        *,
        cost_limit: float = 0.0,
        lagrangian_lr: float = 0.05,
        initial_multiplier: float = 0.0,
        cost_key: str = "cost",
        cost_gamma: float | None = None,
        cost_vf_lr: float | None = None,
        cost_net_arch: tuple[int, ...] = (64, 64),
        **kwargs: Any,
    ) -> None:
        for name, value in (
            ("cost_limit", cost_limit),
            ("lagrangian_lr", lagrangian_lr),
            ("initial_multiplier", initial_multiplier),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not np.isfinite(value)
                or value < 0
            ):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not isinstance(cost_key, str) or not cost_key:
            raise TypeError(f"cost_key must be a non-empty str, got {cost_key!r}")
        if not cost_net_arch or any(not isinstance(n, int) or n < 1 for n in cost_net_arch):
            raise ValueError(f"cost_net_arch must be positive layer sizes, got {cost_net_arch!r}")
        self.cost_limit = float(cost_limit)
        self.lagrangian_lr = float(lagrangian_lr)
        self.lagrange_multiplier = float(initial_multiplier)
        self.cost_key = cost_key
        self.cost_gamma_arg = cost_gamma
        self.cost_vf_lr = cost_vf_lr
        self.cost_net_arch = tuple(cost_net_arch)
        super().__init__(policy, env, **kwargs)

    # ----------------------------------------------------------------- set-up
    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.observation_space, spaces.Box):
            raise TypeError(f"PPOLagrangian needs a Box observation space, got {self.observation_space!r}")
        dim = get_flattened_obs_dim(self.observation_space)
        layers: list[th.nn.Module] = []
        for width in self.cost_net_arch:
            layers += [th.nn.Linear(dim, width), th.nn.Tanh()]
            dim = width
        layers.append(th.nn.Linear(dim, 1))
        self.cost_critic = th.nn.Sequential(*layers).to(self.device)
        lr = self.cost_vf_lr if self.cost_vf_lr is not None else self.lr_schedule(1.0)
        self.cost_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=lr)
        self.cost_gamma = self.gamma if self.cost_gamma_arg is None else float(self.cost_gamma_arg)
        self._episode_costs: collections.deque[float] = collections.deque(maxlen=100)
        self._running_cost = np.zeros(self.n_envs)
        self._rollout_costs: list[np.ndarray] = []
        self._rollout_finished: list[float] = []
        self._bootstrap: list[tuple[int, int, np.ndarray]] = []

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        names, other = super()._get_torch_save_params()
        return [*names, "cost_critic", "cost_optimizer"], other

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_rollout_costs", "_bootstrap"]

    # ----------------------------------------------------------------- rollouts
    def cost_values(self, obs: np.ndarray) -> np.ndarray:
        """The cost critic ``V_c`` at a batch of observations ``(B, *obs_shape)`` → ``(B,)``."""
        with th.no_grad():
            t = th.as_tensor(obs, device=self.device)
            t = cast(th.Tensor, preprocess_obs(t, self.observation_space)).float().reshape(len(obs), -1)
            return self.cost_critic(t).squeeze(-1).cpu().numpy().astype(np.float64)

    def _record(self, locals_: dict[str, Any]) -> None:
        infos, dones = locals_["infos"], locals_["dones"]
        c = np.array([float(info.get(self.cost_key, 0.0)) for info in infos])
        if not np.all(np.isfinite(c)):
            raise ValueError(f"info[{self.cost_key!r}] must be finite, got {c.tolist()}")
        step = len(self._rollout_costs)
        self._rollout_costs.append(c)
        self._running_cost += c
        for i, done in enumerate(dones):
            if not done:
                continue
            info = infos[i]
            if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                self._bootstrap.append((step, i, np.asarray(info["terminal_observation"])))
            self._rollout_finished.append(float(self._running_cost[i]))
            self._episode_costs.append(float(self._running_cost[i]))
            self._running_cost[i] = 0.0

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        self._rollout_costs, self._rollout_finished, self._bootstrap = [], [], []
        recorder = _CostRecorder(callback, self._record)
        recorder.init_callback(self)
        return super().collect_rollouts(env, recorder, rollout_buffer, n_rollout_steps)

    # ----------------------------------------------------------------- the update
    def episode_cost_estimate(self) -> float | None:
        """``Ĵ_c``: the mean cost of the episodes finished in the last rollout, else of the last 100."""
        if self._rollout_finished:
            return float(np.mean(self._rollout_finished))
        if self._episode_costs:
            return float(np.mean(self._episode_costs))
        return None

    def train(self) -> None:
        buf = self.rollout_buffer
        costs = np.stack(self._rollout_costs)  # (T, N)
        T, N = costs.shape
        obs = np.asarray(buf.observations)
        values = self.cost_values(obs.reshape(T * N, *obs.shape[2:])).reshape(T, N)
        for step, i, terminal in self._bootstrap:
            costs[step, i] += self.cost_gamma * self.cost_values(terminal[None])[0]
        last_obs = np.asarray(self._last_obs)
        last_values = self.cost_values(last_obs)
        cost_adv, cost_ret = gae(
            costs,
            values,
            np.asarray(buf.episode_starts),
            last_values,
            np.asarray(self._last_episode_starts),
            self.cost_gamma,
            self.gae_lambda,
        )
        jc = self.episode_cost_estimate()
        if jc is not None:
            self.lagrange_multiplier = multiplier_step(
                self.lagrange_multiplier, jc, self.cost_limit, self.lagrangian_lr
            )
            self.logger.record("lagrangian/episode_cost", jc)
        self.logger.record("lagrangian/multiplier", self.lagrange_multiplier)
        buf.advantages = combined_advantages(
            np.asarray(buf.advantages, dtype=np.float64), cost_adv, self.lagrange_multiplier
        ).astype(np.float32)
        super().train()
        self._train_cost_critic(obs.reshape(T * N, *obs.shape[2:]), cost_ret.reshape(-1))

    def _train_cost_critic(self, obs: np.ndarray, returns: np.ndarray) -> None:
        # a Box observation space: a tensor (a Dict space would give a dict of them)
        x = cast(th.Tensor, preprocess_obs(th.as_tensor(obs, device=self.device), self.observation_space))
        x = x.float().reshape(len(obs), -1)
        y = th.as_tensor(returns, dtype=th.float32, device=self.device)
        n = len(obs)
        bs = min(self.batch_size, n)
        losses = []
        for _ in range(self.n_epochs):
            perm = th.as_tensor(
                np.random.default_rng(int(self.num_timesteps)).permutation(n), device=self.device
            )
            for start in range(0, n, bs):
                idx = perm[start : start + bs]
                loss = th.nn.functional.mse_loss(self.cost_critic(x[idx]).squeeze(-1), y[idx])
                self.cost_optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.cost_critic.parameters(), self.max_grad_norm)
                self.cost_optimizer.step()
                losses.append(float(loss.item()))
        self.logger.record("lagrangian/cost_value_loss", float(np.mean(losses)))
