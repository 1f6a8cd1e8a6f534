"""The heat maps of summary rows: a file per call, missing combinations allowed, empty input refused."""

from __future__ import annotations

import pytest

from safe_envs.evaluation.plots import plot_heatmaps


def test_heatmaps_write_a_figure_with_a_missing_cell(tmp_path):
    rows = [
        {"env": "a", "policy": "max", "violation_rate": 0.0, "relaxed_fraction": 0.5},
        {"env": "a", "policy": "min", "violation_rate": 1.0, "relaxed_fraction": 0.0},
        {"env": "b", "policy": "max", "violation_rate": 0.2, "relaxed_fraction": 0.1},  # no (b, min)
    ]
    panels = {"violation_rate": "violating", "relaxed_fraction": "relaxed"}
    path = plot_heatmaps(tmp_path / "h.png", rows, panels, title="t")
    assert path == tmp_path / "h.png" and path.stat().st_size > 1000
    with pytest.raises(ValueError, match="at least one"):
        plot_heatmaps(tmp_path / "e.png", [], panels)
    with pytest.raises(KeyError):
        plot_heatmaps(tmp_path / "k.png", rows, {"nope": "x"})
