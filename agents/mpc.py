"""LTV-MPC trajectory-tracking agent for the tractor-trailer environments (T eq. 4.47–4.50).

The numerics (linearisation about the reference, forward-Euler discretisation, condensed QP solved
with DAQP) live in :mod:`safe_envs.tractor_trailer.mpc`, because the environment needs them for its
own ``info["nominal_action"]`` and ``safe_envs`` must not import ``agents`` (imports run
``safe_envs → shields``, ``agents`` on top). This module is the public policy: it reads the reference
and the time index from the environment and the state from ``info["state_estimate"]``, so it works on
any tractor-trailer env, shielded or not, with its own horizon and weights.

Example:
    >>> import gymnasium as gym, safe_envs
    >>> from agents.mpc import TractorTrailerMPC
    >>> env = gym.make("safe_envs/TractorTrailerTurn-v2")
    >>> policy = TractorTrailerMPC(env, horizon=8)
    >>> obs, info = env.reset(seed=0)
    >>> action = policy(obs, info)
    >>> env.action_space.contains(action), policy.last.status
    (True, 'optimal')
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.tractor_trailer import LTVMPC, MPCResult, TractorTrailerEnv
from safe_envs.typing import ArrayLike

__all__ = ["LTVMPC", "MPCResult", "TractorTrailerMPC"]


class TractorTrailerMPC:
    """LTV-MPC policy ``(obs, info) -> action`` for ``safe_envs/TractorTrailer*`` environments.

    Args:
        env: the (possibly wrapped) tractor-trailer env; its ``unwrapped`` provides the reference.
        horizon: prediction horizon ``N`` (T §4.6: 5).
        Q, P, R: diagonal weights (default :func:`safe_envs.tractor_trailer.mpc_weights` of the env's
            steering mode, T §4.6 and §4.6.1; SSTTR's ``R`` weighs ``[a, δ1]``, the angle in rad).
        state_bounds: enforce the T Table 4.1 state bounds in the QP.

    Attributes:
        last: the last :class:`~safe_envs.tractor_trailer.MPCResult` (solve time, predictions).
    """

    def __init__(
        self,
        env: gym.Env,
        horizon: int = 5,
        Q: Any = None,
        P: Any = None,
        R: Any = None,
        state_bounds: bool = True,
    ) -> None:
        base = env.unwrapped
        if not isinstance(base, TractorTrailerEnv):
            raise TypeError(f"env must be a tractor-trailer env, got {type(base).__name__}")
        self.env = base
        self.mpc = LTVMPC(
            base.steering, horizon=horizon, dt=base.dt, Q=Q, P=P, R=R, state_bounds=state_bounds
        )
        self.last: MPCResult | None = None

    def solve(self, state: np.ndarray, t: int) -> MPCResult:
        """Solve at ``state`` for reference time index ``t``.

        SSTTR (``"single"``): the plan starts from the steering angle the env applied last
        (:attr:`~safe_envs.tractor_trailer.TractorTrailerEnv.steering_angle`), so its first angle keeps
        T Table 4.1's rate limit of 1.5 rad/s.
        """
        xr, ur = self.env.reference_window(int(t), self.mpc.N)
        prev = self.env.steering_angle if self.env.steering == "single" else None
        self.last = self.mpc.solve(state, xr, ur, steering_prev=prev)
        return self.last

    def __call__(self, obs: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        """The action for the last ``info`` (uses ``state_estimate`` and ``time_index``)."""
        res = self.solve(np.asarray(info["state_estimate"], dtype=float), int(info["time_index"]))
        space = self.env.action_space
        return np.clip(res.u / self.env.action_scale, space.low, space.high).astype(space.dtype)
