"""Road profiles for the quarter car: a cosine bump and seeded ISO 8608 random roads (*proposed*).

A road is a callable ``t ↦ (z_r, ż_r)``: road height (m) and its time derivative (m/s) under the wheel
at time ``t`` (s). Both roads and their parameters are described in docs/envs/suspension.md.
"""

from __future__ import annotations

import copy
from typing import Any, Protocol, overload

import numpy as np

from safe_envs.core import check_nonnegative, check_positive

__all__ = ["ISO_CLASSES", "CosineBump", "ISO8608Road", "Road"]

#: ISO 8608 geometric-mean displacement PSD ``G_d(n0)`` at ``n0 = 0.1 cycles/m`` per class, m³.
ISO_CLASSES: dict[str, float] = {
    c: 16e-6 * 4.0**i for i, c in enumerate("ABCDEFGH")
}  # A 16e-6, B 64e-6, C 256e-6, D 1024e-6, ..., H 262144e-6


class Road(Protocol):
    """Road height (m) and road velocity (m/s) under the wheel at time ``t`` (s)."""

    def __call__(self, t: float) -> tuple[float, float]: ...

    def velocities(self, t: np.ndarray) -> np.ndarray:
        """Road velocities ``ż_r`` (m/s) at the times ``t`` (s), vectorised (the preview sensor)."""
        ...


class CosineBump:
    """Single cosine bump ``z_r = A/2 (1 − cos(2π (t − t0)/T))`` on ``[t0, t0 + T]`` (peak ``A``), else 0.

    Args:
        amplitude: peak height ``A``, m (≥ 0).
        duration: bump duration ``T``, s (> 0).
        t0: time the wheel reaches the bump, s (≥ 0).
    """

    def __init__(self, amplitude: float = 0.1, duration: float = 0.5, t0: float = 0.5) -> None:
        self.amplitude = check_nonnegative("amplitude", amplitude)
        self.duration = check_positive("duration", duration)
        self.t0 = check_nonnegative("t0", t0)

    @overload
    def __call__(self, t: float) -> tuple[float, float]: ...
    @overload
    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def __call__(self, t: float | np.ndarray) -> tuple[Any, Any]:
        """Road height (m) and road velocity (m/s) at time ``t`` (s); an array of times gives arrays."""
        if np.ndim(t) == 0:
            tau = t - self.t0
            if tau < 0.0 or tau > self.duration:
                return 0.0, 0.0
            w = 2.0 * np.pi / self.duration
            return 0.5 * self.amplitude * (1.0 - np.cos(w * tau)), 0.5 * self.amplitude * w * np.sin(w * tau)
        times = np.asarray(t, dtype=float)
        tau = times - self.t0
        w = 2.0 * np.pi / self.duration
        inside = (tau >= 0.0) & (tau <= self.duration)
        return np.where(inside, 0.5 * self.amplitude * (1.0 - np.cos(w * tau)), 0.0), self.velocities(times)

    def velocities(self, t: np.ndarray) -> np.ndarray:
        """Road velocities (m/s) at the times ``t`` (s), as :meth:`__call__` gives them."""
        tau = np.asarray(t, dtype=float) - self.t0
        w = 2.0 * np.pi / self.duration
        inside = (tau >= 0.0) & (tau <= self.duration)
        return np.where(inside, 0.5 * self.amplitude * w * np.sin(w * tau), 0.0)


class ISO8608Road:
    """Seeded ISO 8608 random road as a sum of ``n_waves`` cosines, driven at ``speed`` m/s.

    Displacement PSD ``G_d(n) = G_d(n0) (n/n0)^−2``, ``n0 = 0.1 cycles/m``, spatial frequencies
    log-spaced on ``[0.011, 2.83]`` cycles/m (ISO 8608 band). ``z(s) = Σ √(2 G_d(n_i) Δn_i)
    cos(2π n_i s + φ_i)``, phases ``φ_i ~ U(0, 2π)`` from ``rng``. The road is faded in with a smoothstep
    over ``fade_in`` seconds so the car starts at rest in equilibrium.

    Args:
        road_class: ISO 8608 class, a key of :data:`ISO_CLASSES` (``"A"`` … ``"H"``).
        rng: generator of the phases (the env passes its ``np_random``).
        speed: driving speed, m/s (> 0).
        n_waves: number of cosines (≥ 1).
        fade_in: smoothstep fade-in time, s (≥ 0; 0: no fade-in).
    """

    def __init__(
        self,
        road_class: str,
        rng: np.random.Generator,
        speed: float = 20.0,
        n_waves: int = 200,
        fade_in: float = 1.0,
    ) -> None:
        if road_class not in ISO_CLASSES:
            raise ValueError(f"road_class must be one of {sorted(ISO_CLASSES)}, got {road_class!r}")
        if isinstance(n_waves, bool) or not isinstance(n_waves, int | np.integer) or n_waves < 1:
            raise ValueError(f"n_waves must be a positive int, got {n_waves!r}")
        edges = np.geomspace(0.011, 2.83, n_waves + 1)
        n = np.sqrt(edges[1:] * edges[:-1])
        amp = np.sqrt(2.0 * ISO_CLASSES[road_class] * (n / 0.1) ** -2.0 * np.diff(edges))
        self.omega = 2.0 * np.pi * n * check_positive("speed", speed)  # rad/s
        self.amp = amp
        self.phase = rng.uniform(0.0, 2.0 * np.pi, n_waves)
        self.fade_in = check_nonnegative("fade_in", fade_in)

    def with_phase(self, phase: np.ndarray) -> ISO8608Road:
        """This road's class, speed and fade-in with other phases (rad): ``(n_waves,)`` is one road,
        ``(B, n_waves)`` ``B`` roads evaluated together, whose :meth:`__call__` and :meth:`velocities`
        then take one time per road (``(B,)`` s; the batched env)."""
        phase = np.asarray(phase, dtype=float)
        if phase.ndim not in (1, 2) or phase.shape[-1] != self.phase.shape[-1]:
            raise ValueError(
                f"phase must have shape ({self.phase.shape[-1]},) or (B, {self.phase.shape[-1]}), got {phase.shape}"
            )
        road = copy.copy(self)
        road.phase = phase
        return road

    @overload
    def __call__(self, t: float) -> tuple[float, float]: ...
    @overload
    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def __call__(self, t: float | np.ndarray) -> tuple[Any, Any]:
        """Road height (m) and road velocity (m/s) at time ``t`` (s); an array of times gives arrays
        (one time per road for a batch of roads, :meth:`with_phase`)."""
        if np.ndim(t) == 0 and self.phase.ndim == 1:
            arg = self.omega * t + self.phase
            z = float(self.amp @ np.cos(arg))
            zd = float(-(self.amp * self.omega) @ np.sin(arg))
            if self.fade_in > 0.0 and t < self.fade_in:
                s = t / self.fade_in
                w, wd = s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / self.fade_in
                return w * z, w * zd + wd * z
            return z, zd
        t = np.asarray(t, dtype=float)
        arg = np.multiply.outer(t, self.omega) + self.phase
        za, zda = np.cos(arg) @ self.amp, np.sin(arg) @ -(self.amp * self.omega)
        if self.fade_in > 0.0:
            ramp = t < self.fade_in
            s = t / self.fade_in
            w, wd = s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / self.fade_in
            za, zda = np.where(ramp, w * za, za), np.where(ramp, w * zda + wd * za, zda)
        return za, zda

    def velocities(self, t: np.ndarray) -> np.ndarray:
        """Road velocities (m/s) at the times ``t`` (s), faded in as in :meth:`__call__` (a batch of
        roads, :meth:`with_phase`: one time per road)."""
        t = np.asarray(t, dtype=float)
        arg = np.multiply.outer(t, self.omega) + self.phase
        zd = np.sin(arg) @ -(self.amp * self.omega)
        ramp = (t < self.fade_in) & (t >= 0.0)
        if ramp.any():
            s = t[ramp] / self.fade_in
            z = np.cos(arg[ramp]) @ self.amp
            zd[ramp] = s * s * (3.0 - 2.0 * s) * zd[ramp] + 6.0 * s * (1.0 - s) / self.fade_in * z
        return np.asarray(zd)
