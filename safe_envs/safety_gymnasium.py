"""The Safety-Gymnasium step convention for safe-RL libraries that expect it.

Safety-Gymnasium and OmniSafe step an env as ``obs, reward, cost, terminated, truncated, info`` (a
6-tuple). Our envs keep Gymnasium's 5-tuple and put the cost in ``info["cost"]`` (1.0 when any barrier
on the true state is below ``−1e-9``), so the conversion is one line; :class:`SafetyGymnasiumStep` does
it for a (shielded) env::

    >>> import gymnasium as gym, safe_envs
    >>> from safe_envs.safety_gymnasium import SafetyGymnasiumStep
    >>> env = SafetyGymnasiumStep(gym.make("safe_envs/ACCShielded-v2", duration_s=1.0))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, cost, terminated, truncated, info = env.step(env.action_space.high)
    >>> cost
    0.0

Safety-Gymnasium's own ``Gymnasium2SafetyGymnasium`` wrapper reads the same ``info["cost"]``. (The
``safety-gymnasium`` 1.0 package pins gymnasium 0.28.1, mujoco 2.3.3 and pygame 2.1.0, so it does not
install beside this project's gymnasium ≥ 0.29; this adapter has no dependency on it.)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from safe_envs.typing import ArrayLike

__all__ = ["SafetyGymnasiumStep"]


class SafetyGymnasiumStep:
    """Adapter: ``step`` returns ``(obs, reward, cost, terminated, truncated, info)``; the rest is the env's.

    Args:
        env: any env that reports ``info["cost"]`` (every safe_envs env, shielded or not).
    """

    def __init__(self, env: gym.Env) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"env must be a gymnasium.Env, got {type(env).__name__}")
        self.env = env
        self.action_space = env.action_space
        self.observation_space = env.observation_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        return self.env.reset(seed=seed, options=options)

    def step(self, action: ArrayLike) -> tuple[Any, float, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise KeyError("the env's info has no 'cost'; SafetyGymnasiumStep needs info['cost'] every step")
        return obs, float(reward), float(info["cost"]), terminated, truncated, info

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    @property
    def unwrapped(self) -> gym.Env:
        return self.env.unwrapped
