"""The Ray backend of run_grid gives the serial backend's episode records; errors name the extra."""

from __future__ import annotations

import sys

import pytest

from safe_envs.evaluation.distributed import chunk_runs, import_ray
from safe_envs.evaluation.runner import grid_runs, run_grid
from safe_envs.tools.cli import EvalConfig
from tests.tolerance import assert_floats_close, assert_records_close

ACC = "safe_envs/ACC-v2"
SHORT = {"dt": 0.2, "duration_s": 24.0}  # 120 coarse steps: the max policy reaches the braking barrier
TIMING = ("t", "mean_solve_time_s")  # wall-clock entries differ between two runs


def _strip(rows):
    return [{k: v for k, v in row.items() if k not in TIMING} for row in rows]


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray", reason="the ray extra is not installed")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_rows_equal_serial_rows(ray_local):
    grid = dict(envs=[ACC], policies=["max", "random"], shields=("off", "on"), seeds=range(5))
    record = [(ACC, "max", "on", 3), (ACC, "random", "off", 0)]
    serial = run_grid(**grid, env_kwargs=SHORT, record=record, progress=False)
    dist = run_grid(**grid, env_kwargs=SHORT, record=record, progress=False, executor="ray", chunk_size=2)
    assert len(dist.rows) == 20
    assert_records_close(_strip(dist.rows), _strip(serial.rows))  # two processes: floats within tolerance
    assert [(r["policy"], r["shield"], r["seed"]) for r in dist.rows] == [
        (p, s, k) for p in ("max", "random") for s in ("off", "on") for k in range(5)
    ]
    assert any(r["intervention_rate"] > 0 for r in dist.rows)  # the shield acted: the comparison has teeth
    assert dist.recorded.keys() == serial.recorded.keys() == set(record)
    for key in record:
        assert_floats_close(dist.recorded[key].trace().h, serial.recorded[key].trace().h)
        assert_floats_close(dist.recorded[key].trace().u, serial.recorded[key].trace().u)


def test_chunks_stay_within_one_cell_and_keep_the_order():
    runs = grid_runs([ACC], ["max", "zero"], ("on",), range(3))
    chunks = chunk_runs(runs, 2)
    assert [len(c) for c in chunks] == [2, 1, 2, 1]
    assert [r for c in chunks for r in c] == runs
    assert all(len({r[:3] for r in c}) == 1 for c in chunks)
    with pytest.raises(ValueError, match="chunk_size"):
        chunk_runs(runs, 0)


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ImportError, match=r"safe-envs\[ray\]"):
        import_ray()
    with pytest.raises(ImportError, match=r"safe-envs\[ray\]"):
        run_grid(
            [ACC], ["zero"], ("off",), [0], env_kwargs={"duration_s": 0.1}, executor="ray", progress=False
        )


def test_backend_arguments_are_checked():
    with pytest.raises(ValueError, match="executor must be one of"):
        run_grid([ACC], ["zero"], ("off",), [0], executor="dask")
    with pytest.raises(ValueError, match="need executor='ray'"):
        run_grid([ACC], ["zero"], ("off",), [0], ray_address="auto")
    with pytest.raises(ValueError, match="needs executor 'ray'"):
        EvalConfig(ray_address="auto")
    assert EvalConfig(executor="ray", ray_address="auto").ray_address == "auto"
    with pytest.warns(DeprecationWarning, match="executor"):  # the former name still works
        assert EvalConfig(backend="ray", ray_address="auto").executor == "ray"
    with pytest.warns(DeprecationWarning, match="executor"), pytest.raises(ValueError, match="one of"):
        run_grid([ACC], ["zero"], ("off",), [0], backend="dask")


def test_command_line_options():
    from safe_envs.evaluation.config import parse_config

    cfg = parse_config(EvalConfig, ["--executor", "ray", "--ray-address", "ray://head:10001"])
    assert (cfg.executor, cfg.ray_address) == ("ray", "ray://head:10001")
    assert parse_config(EvalConfig, []).executor == "serial"
    with pytest.warns(DeprecationWarning, match="--executor"):
        assert parse_config(EvalConfig, ["--backend", "ray"]).executor == "ray"
    with pytest.raises(SystemExit):
        parse_config(EvalConfig, ["--ray-address", "auto"])  # needs --executor ray: a usage error
    with pytest.raises(SystemExit):
        parse_config(EvalConfig, ["--executor", "dask"])


def test_tune_trial_reports_the_aggregates_of_its_margin():
    from scripts.tune_shield import trial

    base = {"env": ACC, "policies": ["max"], "seeds": 2, "seed0": 100000, "env_kwargs": SHORT}
    loose, tight = trial({**base, "margin": 0.0}), trial({**base, "margin": 0.5})
    assert loose.keys() == {"violation_rate", "intervention_rate", "min_h", "return"}
    assert tight["min_h"] > loose["min_h"]  # a margin keeps the state further inside the safe set


def test_workers_run_with_one_blas_thread(ray_local):
    from safe_envs.evaluation.distributed import THREAD_VARS, _task_runtime_env

    opts = _task_runtime_env(ray_local)  # the fixture's job sets no thread variables: per-task ones
    assert opts == {"runtime_env": {"env_vars": dict.fromkeys(THREAD_VARS, "1")}}

    def env_vars():
        import os

        return {k: os.environ.get(k) for k in THREAD_VARS}

    seen = ray_local.get(ray_local.remote(num_cpus=1, **opts)(env_vars).remote())
    assert seen == dict.fromkeys(THREAD_VARS, "1")
