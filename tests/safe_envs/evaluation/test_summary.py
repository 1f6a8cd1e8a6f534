"""Summary rows against hand-computed numbers; the table printer's three layouts."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.evaluation.summary import (
    ANY_POLICY_COLUMNS,
    EVALUATE_COLUMNS,
    Column,
    format_table,
    general,
    summarise,
    summary_rows,
)


def _ep(violated, min_h, pen, interv, relaxed, success, r, solve, collision=False, steps=100):
    return {
        "violated": violated,
        "violation_steps": 7 if violated else 0,
        "collision": collision,
        "min_h": min_h,
        "max_penetration": pen,
        "intervention_rate": interv,
        "mean_correction": 2 * interv,
        "relaxed_steps": relaxed,
        "infeasible_steps": 0,
        "success": success,
        "r": r,
        "l": steps,
        "mean_solve_time_s": solve,
    }


ROWS = [
    {"env": "A", "policy": "max", "shield": "off", **_ep(True, -2.0, 2.0, 0.0, 0, False, 10.0, 0.0)},
    {"env": "A", "policy": "max", "shield": "off", **_ep(False, 1.0, 0.0, 0.0, 0, True, 20.0, 0.0)},
    {"env": "A", "policy": "max", "shield": "on", **_ep(False, 0.5, 0.0, 0.25, 3, True, 30.0, 1e-5)},
]


def test_summarise_hand_computed():
    s = summarise(ROWS[:2])
    assert s["episodes"] == 2
    assert s["violation_rate"] == 0.5 and s["collision_rate"] == 0.0 and s["success_rate"] == 0.5
    assert s["min_h"] == -2.0 and s["max_penetration"] == 2.0
    assert s["return"] == 15.0 and s["length"] == 100.0
    on = summarise(ROWS[2:])
    assert on["intervention_rate"] == 0.25 and on["mean_correction"] == 0.5 and on["relaxed_steps"] == 3
    assert on["shield_us"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="at least one"):
        summarise([])


def test_summary_rows_group_in_order_of_appearance():
    out = summary_rows(ROWS)
    assert [(r["env"], r["policy"], r["shield"], r["episodes"]) for r in out] == [
        ("A", "max", "off", 2),
        ("A", "max", "on", 1),
    ]


def test_fixed_table_aligns_headers_with_the_value_formats():
    text = format_table(summary_rows(ROWS), EVALUATE_COLUMNS)
    head, first, _ = text.split("\n")
    assert head.startswith("env" + " " * 32 + "policy    shield    n dist   viol")
    assert first.startswith("A" + " " * 34 + "max       off       2    2   0.50")
    assert head.endswith("return µs/step") and first.endswith("   0.50        15     0.0")
    two = format_table([{"a": 1.5, "b": 2}], [Column("a", fmt="{:>5.1f} ({row[b]})", width=5)])
    assert two == "    a\n  1.5 (2)"


def test_markdown_and_grid_tables():
    rows = [{"k": "x", "v": 0.123456}, {"k": "long name"}]
    cols = [Column("k"), Column("v", "value", general(3))]
    assert format_table(rows, cols, style="markdown") == (
        "| k | value |\n|---|---|\n| x | 0.123 |\n| long name | - |"
    )
    grid = [Column("k", fmt=general(3), missing=""), Column("v", fmt=general(3), missing="")]
    assert format_table(rows, grid, style="grid") == (
        "k         | v    \n----------+------\nx         | 0.123\nlong name |      "
    )
    assert format_table(rows[:1], cols, header=False, indent="  ", style="markdown") == "  | x | 0.123 |"
    with pytest.raises(ValueError, match="style must be one of"):
        format_table(rows, cols, style="html")


def test_counts_relaxed_fraction_and_collision_episodes_on_a_constructed_run():
    """Three episodes of 100, 50 and 250 steps with 10, 0 and 30 relaxed steps: 40 of 400 steps; two
    of them collide (one without a barrier violation: a contact the barriers do not model)."""
    rows = [
        _ep(True, -0.5, 0.5, 0.2, 10, False, 1.0, 0.0, collision=True, steps=100),
        _ep(False, 0.1, 0.0, 0.1, 0, True, 2.0, 0.0, collision=True, steps=50),
        _ep(True, -0.1, 0.1, 0.3, 30, False, 3.0, 0.0, collision=False, steps=250),
    ]
    s = summarise(rows)
    assert s["episodes"] == 3 and s["steps"] == 400
    assert s["relaxed_steps"] == 40 and s["relaxed_fraction"] == pytest.approx(0.1)
    assert s["relaxed_fraction"] != pytest.approx(s["relaxed_steps"] / (3 * 100))  # not per 100-step episode
    assert s["violating_episodes"] == 2 and s["violation_steps"] == 14
    assert s["collision_episodes"] == 2 and s["collision_rate"] == pytest.approx(2 / 3)
    assert s["max_penetration"] == 0.5 and s["length"] == pytest.approx(400 / 3)
    assert "deadlock_episodes" not in s  # no row carries the flag: a blank cell, not a zero
    flagged = [{**rows[0], "deadlock": True}, {**rows[1], "deadlock": False}, {**rows[2], "deadlock": True}]
    assert summarise(flagged)["deadlock_episodes"] == 2


def test_any_policy_table_shows_counts_percentages_and_a_blank_deadlock_cell():
    rows = [_ep(True, -0.5, 0.5, 0.25, 10, False, 1.0, 0.0, collision=True, steps=400)]
    row = {"env": "acc", "policy": "max", "shield": "on", **summarise(rows)}
    flagged = {**row, "env": "tt", **summarise([{**rows[0], "deadlock": True}])}
    lines = format_table([row, flagged], ANY_POLICY_COLUMNS, style="markdown").split("\n")
    assert lines[0].startswith(
        "| env | policy | shield | episodes | distinct | violating episodes | p(violation) ≤ | violation steps "
        "| collisions | p(collision) ≤ |"
    )
    # 1 violating and 1 collision episode of 1: both bounds are 1
    assert lines[2] == "| acc | max | on | 1 | 1 | 1 | 1 | 7 | 1 | 1 | 0.5 | 2.5% | 0.25 | 0.00 |  |"
    assert lines[3].endswith("| 0.25 | 0.00 | 1 |")


def test_distinct_episodes_counts_repeated_episodes_once():
    """Three seeds of one deterministic episode and one different episode: 4 episodes, 2 distinct; a
    change in any fingerprint field (here the return's last bit) makes an episode distinct."""
    one = _ep(False, 0.25, 0.0, 0.1, 2, True, 29.2, 1e-5)
    other = _ep(False, 0.25, 0.0, 0.1, 2, True, 31.0, 1e-5)
    s = summarise([one, dict(one), dict(one), other])
    assert s["episodes"] == 4 and s["distinct_episodes"] == 2
    nudged = {**one, "r": float(np.nextafter(29.2, 30.0))}
    assert summarise([one, nudged])["distinct_episodes"] == 2
    assert summarise([one, {**one, "mean_solve_time_s": 2e-5}])["distinct_episodes"] == 1  # timing only
    blank = {**one, "mean_correction": float("nan")}  # e.g. a statistic an unshielded run leaves undefined
    assert summarise([blank, {**blank, "mean_correction": float("nan")}])["distinct_episodes"] == 1
