"""The single-env path of :class:`shields.statistics.SafetyStatistics` (Python floats) equals its array path."""

from __future__ import annotations

import numpy as np

from shields.statistics import SafetyStatistics


def _infos(rng: np.random.Generator, steps: int) -> list[tuple[float, dict]]:
    out = []
    for k in range(steps):
        h = rng.normal(0.5, 1.0, 2)
        if k % 17 == 5:
            h[1] = np.nan
        if k % 23 == 7:
            h[0] = -np.inf
        info = {
            "h": h,
            "cost": float(np.min(h) < 0),
            "violation": bool(np.min(h) < 0),
            "collision": bool(k % 31 == 3),
            "success": k == steps - 1,
        }
        if k % 2:
            info.update(
                shield_status=["optimal", "relaxed", "infeasible", "invalid_input"][k % 4],
                shield_intervened=bool(k % 3),
                shield_intervention=float(rng.random()),
                shield_solve_time_s=1e-5 * k,
            )
        if k % 5 == 0:
            info["penetration"] = float(rng.random()) if k % 10 else np.nan
        if k % 7 == 0:
            info["deadlock"] = np.bool_(True)
        out.append((float(rng.normal()), info))
    return out


def test_scalar_path_equals_the_array_path():
    # the reference: the array path of two equal episodes side by side (every value broadcast)
    fast, ref = SafetyStatistics(1, record_time=False), SafetyStatistics(2, record_time=False)
    for episode in range(3):
        fast.start()
        ref.start()
        steps = _infos(np.random.default_rng(100000 + episode), 120)
        fast.observe_state(steps[0][1])
        ref.observe_state({**steps[0][1], "h": np.stack([steps[0][1]["h"]] * 2)})
        for reward, info in steps:
            fast.observe_step(reward, info)
            ref.observe_step(reward, {**info, "h": np.stack([info["h"]] * 2)})
        a, b = fast.summary(), ref.summary()
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key][:1], err_msg=key)
            np.testing.assert_array_equal(b[key][0], b[key][1], err_msg=key)
    assert np.isnan(a["min_h"]).all() and a["relaxed_steps"][0] > 0 and a["deadlock_steps"][0] > 0
    np.testing.assert_array_equal(fast.sums, ref.sums[:, :1])
    np.testing.assert_array_equal(fast.maxima, ref.maxima[:, :1])


def test_scalar_path_hands_non_scalar_values_to_the_array_path():
    stats = SafetyStatistics(1)
    info = {"h": np.array([1.0, 2.0], np.float32), "cost": np.array([0.0]), "violation": False}
    stats.observe_step(np.array([1.5]), info)
    stats.observe_step(0.5, {"h": np.array([3.0, -0.5]), "cost": 1.0, "violation": True})
    assert stats.sums[:4, 0].tolist() == [2.0, 2.0, 1.0, 1.0]  # reward, length, cost, violation steps
    assert stats.maxima[0, 0] == 0.5  # −min h
