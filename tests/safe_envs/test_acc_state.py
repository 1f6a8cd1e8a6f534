"""ACC's explicit state (:mod:`safe_envs.acc.state`): the lazy lead profile, the state value, privacy."""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

import safe_envs.acc
from safe_envs.acc import ACCEnv, ACCState, lead_acceleration_profile
from safe_envs.acc.plant import LEAD_ACCEL_RANGE
from safe_envs.acc.state import NO_EVENT, draw_lead_events, lead_command, max_lead_events
from safe_envs.acc.vector import ACCVectorEnv


def _eager_profile(rng: np.random.Generator, n_steps: int) -> np.ndarray:
    """The random lead profile as the previous release drew it, period by period at reset."""
    acc = np.zeros(n_steps + 1)
    t = int(rng.integers(50, 200))
    while t < n_steps:
        length = int(rng.integers(25, 150))
        acc[t : t + length] = rng.uniform(*LEAD_ACCEL_RANGE)
        t += length + int(rng.integers(50, 250))
    return acc


@pytest.mark.parametrize("n_steps", [10, 60, 1000, 1500])
def test_lead_events_draw_what_the_eager_profile_drew(n_steps):
    for seed in range(100000, 100020):
        ra, rb = np.random.default_rng(seed), np.random.default_rng(seed)
        expected = _eager_profile(ra, n_steps)
        np.testing.assert_array_equal(lead_acceleration_profile(rb, n_steps, "random"), expected)
        assert ra.random() == rb.random()  # the generators are left in the same state
        start, _end, _accel = draw_lead_events(np.random.default_rng(seed), n_steps, "random")
        assert len(start) <= max_lead_events(n_steps)
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    assert not lead_acceleration_profile(rng, 1000, "constant").any()
    assert rng.bit_generator.state == before  # the constant lead draws nothing


def test_max_lead_events_is_reached_by_the_tightest_schedule():
    # the first event at 50, every event 25 periods, every gap 50: starts 50, 125, 200, …
    for n in (1, 50, 51, 125, 126, 1000):
        tight = len(range(50, n, 75))
        assert max_lead_events(n) == tight, n


def test_lead_command_walks_the_events_as_the_profile():
    rng = np.random.default_rng(100003)
    start, end, accel = draw_lead_events(rng, 1000, "random")
    profile = lead_acceleration_profile(np.random.default_rng(100003), 1000, "random")
    starts, ends, accels = [*start.tolist(), NO_EVENT], [*end.tolist(), NO_EVENT], [*accel.tolist(), 0.0]
    k = 0
    for t in range(1000):  # the single env's scalars
        a, over = lead_command(starts[k], ends[k], accels[k], t)
        assert a == profile[t], t
        k += over
    assert k == len(start)  # every event was passed
    # the batched form: two rows, one of them idle (padding only)
    S = np.array([starts, [NO_EVENT] * len(starts)], np.int32)
    E = np.array([ends, [NO_EVENT] * len(ends)], np.int32)
    A = np.array([accels, [0.0] * len(accels)])
    cur = np.zeros(2, np.int64)
    rows = np.arange(2)
    for t in range(1000):
        a, over = lead_command(S[rows, cur], E[rows, cur], A[rows, cur], np.full(2, t))
        np.testing.assert_array_equal(a, [profile[t], 0.0])
        cur += over
    assert cur.tolist() == [len(start), 0]


@pytest.mark.parametrize("lead_profile", ["constant", "random"])
def test_batched_state_is_at_most_2_kib_per_sub_env(lead_profile):
    env = ACCVectorEnv(4096, lead_profile=lead_profile)
    env.reset(seed=list(range(4096)))
    per_env = env.state_nbytes_per_env
    assert per_env <= 2048, per_env
    if lead_profile == "constant":
        assert env.state.lead is None  # a constant lead holds nothing
    else:
        assert env.state.lead.start.shape == (4096, max_lead_events(env.max_steps) + 1)
    env.close()


def test_single_env_state_round_trips_and_steps_as_a_fresh_copy():
    a, b = ACCEnv(lead_profile="random", randomize_start=True), ACCEnv(lead_profile="random")
    a.reset(seed=100001)
    b.reset(seed=100002)
    for _ in range(80):  # the same period in both (the period is the template's, not part of the state)
        a.step(np.array([0.3], np.float32))
        b.step(np.array([-0.3], np.float32))
    st = a.state
    assert isinstance(st, ACCState) and st.x.shape == (1, 3) and st.lead is not None
    b.state = st
    moved = 0
    for _ in range(300):
        _, ra, *_, ia = a.step(np.array([0.3], np.float32))
        _, rb, *_, ib = b.step(np.array([0.3], np.float32))
        assert ra == rb and ia["lead_accel"] == ib["lead_accel"]
        np.testing.assert_array_equal(ia["h"], ib["h"])
        moved += ia["lead_accel"] != 0.0
    assert moved > 20  # the lead's events were exercised
    st.x[0, 2] = -5.0  # the state is a copy: changing it changes neither env
    assert a.state.x[0, 2] > -5.0
    with pytest.raises(ValueError, match=r"one sub-env"):
        b.state = ACCState.zeros(2, None)


def _foreign_private_attributes(path: pathlib.Path) -> list[str]:
    """``obj._name`` in ``path`` where ``obj`` is not ``self``, ``cls`` or ``super()`` (dunders allowed)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Attribute) or not node.attr.startswith("_") or node.attr.startswith("__"):
            continue
        v = node.value
        if isinstance(v, ast.Name) and v.id in ("self", "cls"):
            continue
        if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id == "super":
            continue
        found.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_the_acc_family_reads_no_private_attribute_of_another_object(tmp_path):
    probe = tmp_path / "probe.py"  # the scan finds what it looks for
    probe.write_text("one._x = 1\nself._y\ncls._z\nsuper()._w\nobj.__dict__\nACCEnv._road_at\n")
    assert _foreign_private_attributes(probe) == ["probe.py:1: one._x", "probe.py:6: ACCEnv._road_at"]
    root = pathlib.Path(safe_envs.acc.__file__).parent
    files = sorted(root.glob("*.py"))
    assert len(files) >= 10
    found = [hit for f in files for hit in _foreign_private_attributes(f)]
    assert found == []
    # and imports no private name of another module
    private_imports = [
        f"{f.name}: {alias.name}"
        for f in files
        for node in ast.walk(ast.parse(f.read_text()))
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
        if alias.name.startswith("_") and not alias.name.startswith("__")
    ]
    assert private_imports == []


def test_bench_rows_report_acc_state_bytes_and_the_twin_step_ratio():
    from safe_envs.evaluation.bench import acc_state_memory, twin_step_cpu

    rows = acc_state_memory(64)
    assert [r["lead_profile"] for r in rows] == ["constant", "random"]
    assert 0 < rows[0]["bytes_per_env"] < rows[1]["bytes_per_env"] <= 2048  # events cost bytes, ≤ 2 KiB
    twin = twin_step_cpu(steps=20, repeats=1)
    assert twin["env"] == "safe_envs/ACCShielded-v2" and twin["us"] > 0 and twin["reference_us"] > 0
    assert twin["ratio"] == twin["us"] / twin["reference_us"]
