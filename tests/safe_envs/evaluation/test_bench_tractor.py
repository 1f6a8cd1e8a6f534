"""The ``tractor`` section of ``safe-envs-bench``: the batched tractor-trailer rows, nominal off and on."""

import pytest

from safe_envs.evaluation import bench


def test_tractor_rows_time_the_batched_env_with_the_nominal_off_and_on(capsys):
    rows = bench.run_tractor(bench.BenchConfig(sections=("tractor",), quick=True))
    assert [(r["env"], r["N"], r["nominal_info"], r["steps"]) for r in rows] == [
        ("TractorTrailerTurn-v2", 16, False, 2),
        ("TractorTrailerTurn-v2", 16, True, 2),
    ]
    for r in rows:
        assert r["cpu_steps_per_s"] > 0 and r["wall_steps_per_s"] > 0
        assert r["ms_per_step_cpu"] == pytest.approx(1e3 * r["N"] / r["cpu_steps_per_s"], rel=1e-12)
    assert rows[0]["target_steps_per_s"] == 100_000 and rows[1]["target_steps_per_s"] is None
    assert "batched tractor-trailer" in capsys.readouterr().out


def test_tractor_is_a_section_and_others_are_refused():
    assert "tractor" in bench.SECTIONS
    with pytest.raises(ValueError, match="sections must be a non-empty subset"):
        bench.BenchConfig(sections=("tractors",))
    with pytest.raises(ValueError, match="steps"):
        bench.bench_tractor(4, steps=0)
