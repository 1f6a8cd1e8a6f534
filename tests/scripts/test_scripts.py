"""Smoke tests of the commands and scripts at tiny budgets (after SB3's ``tests/test_run.py``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from safe_envs.tools import bench, cli

ROOT = Path(__file__).resolve().parents[2]


def test_evaluate_writes_table_csv_json_and_plot(tmp_path, capsys):
    argv = ["--seeds", "1", "--policies", "max", "--env-kwargs", '{"duration_s": 2.0}']
    cli.evaluate_main([*argv, "--out", str(tmp_path), "--no-progress"])
    out = capsys.readouterr().out
    assert "safe_envs/ACC-v2" in out and "viol" in out
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    by_shield = {row["shield"]: row for row in summary}
    assert by_shield["on"]["violation_rate"] == 0.0
    assert (tmp_path / "episodes.csv").exists() and (tmp_path / "ACC-v2_trace.png").stat().st_size > 0


def test_evaluate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown env"):
        cli.evaluate(cli.EvalConfig(envs=["safe_envs/Nope-v0"]))
    for argv in (["--env-kwargs", "[1, 2]"], ["--policy", "max"], ["--seeds", "0"]):
        with pytest.raises(SystemExit):
            cli.evaluate_main(argv)


def test_bench_quick_agrees_with_reference(tmp_path, capsys):
    pytest.importorskip("cvxpy")
    path = tmp_path / "bench.json"
    assert cli.bench_main(["--quick", "--json", str(path)]) is None  # entry points return nothing
    res = json.loads(path.read_text())
    for row in res["single"]:
        assert row["agree_1e-6"], row
    assert [(r["problem"], r["barriers"]) for r in res["single"]] == [
        ("acc", 2),
        ("suspension", 2),
        ("quadrotor", 1),
        ("ttr16", 16),
        ("ttr26", 26),
    ]
    out = capsys.readouterr().out
    assert "ttr16" in out and "single env step" in out and "env-steps/s" in out
    envs = [r["env"] for r in res["throughput"]["single"]]
    assert envs == [e.removeprefix("safe_envs/") for e in bench.throughput.DEFAULT_ENVS]
    for row in res["throughput"]["single"]:
        assert row["bare_us"] > 0 and row["shielded_ratio"] == row["shielded_us"] / row["reference_us"]
    vector = {r["env"]: r for r in res["throughput"]["vector"]}
    assert vector["ACC-v2"]["native_shielded"] > 0 and vector["ACC-v2"]["N"] == 16
    if res.get("ray") is not None:  # the ray extra is installed
        assert res["ray"]["identical"] and res["ray"]["episodes"] == 4
        assert "speed-up" in out
    assert bench.BenchConfig(quick=True).steps == 3000
    with pytest.raises(SystemExit):
        cli.bench_main(["--steps", "0"])
    with pytest.raises(SystemExit):
        cli.bench_main(["--num-envs", "0"])


def test_console_entry_points_are_library_code_and_scripts_is_not_installed():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["scripts"] == {
        "safe-envs-evaluate": "safe_envs.tools.cli:evaluate_main",
        "safe-envs-bench": "safe_envs.tools.cli:bench_main",
        "safe-envs-fuzz": "safe_envs.tools.fuzz:fuzz_main",
    }
    include = project["tool"]["setuptools"]["packages"]["find"]["include"]
    assert not any(p.startswith("scripts") for p in include)


def test_train_main(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from scripts import train

    env_kwargs = '{"duration_s": 0.5}'
    train.main(["--algo", "ppo", "--steps", "64", "--eval-episodes", "1", "--env-kwargs", env_kwargs])
    result = json.loads(capsys.readouterr().out)
    assert result["training_episodes"] >= 2 and result["eval_shield_on"]["violation_rate"] == 0.0


def test_evaluate_quadrotor_main(tmp_path, capsys):
    from scripts import evaluate_quadrotor as q

    argv = ["--out", str(tmp_path), "--random", "1", "--workers", "1", "--conditions", "field"]
    rows = q.main([*argv, "--configs", "no_shield", "plain_ecbf", "--duration-s", "1.0"])
    assert [r["config"] for r in rows] == ["no_shield", "plain_ecbf"] and rows[0]["n_16"] == 16
    out = capsys.readouterr().out
    assert (
        "## field" in out and "| config | rand seeds | n rand | viol 16 |" in out and "F1 reproduction" in out
    )
    for name in ("results.csv", "episodes.csv", "results.json", "f1.json", "fig4_7_violating_trial.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    with pytest.raises(SystemExit):
        q.main(["--workers", "0"])


def test_evaluate_quadrotor_default_seeds_are_disjoint_from_tuning_and_held_out_seeds():
    from scripts import evaluate_quadrotor as q

    args = q.Args()
    report = range(args.seed_offset, args.seed_offset + args.random)
    assert not set(report) & set(q.TUNING_SEEDS) and not set(report) & set(q.HELD_OUT_SEEDS)
    assert not set(q.TUNING_SEEDS) & set(q.HELD_OUT_SEEDS)
    assert q.seed_label(list(report)) == "report"
    assert q.seed_label([1199, 30_000]) == "tuning" and q.seed_label([5000]) == "held-out"
    assert q.job_seed(q.Job("field", "all", "held_out", 3, 1.0, False)) == 5003
    assert q.job_seed(q.Job("field", "all", "random", 3, 1.0, False)) == args.seed_offset + 3
    with pytest.raises(ValueError, match="--held-out"):
        q.Args(held_out=len(q.HELD_OUT_SEEDS) + 1)


def test_evaluate_quadrotor_held_out_check_and_seed_labels(tmp_path, capsys):
    from scripts import evaluate_quadrotor as q

    argv = ["--out", str(tmp_path), "--random", "1", "--workers", "1", "--conditions", "ideal"]
    rows = q.main([*argv, "--configs", "plain_ecbf", "--duration-s", "0.2", "--seed-offset", "1000"])
    rows += q.main([*argv, "--configs", "plain_ecbf", "--duration-s", "0.2", "--held-out", "2"])
    assert len(rows) == 3 and rows[0]["seeds_rand"] == "1000–1000 (tuning)" and "n_held" not in rows[0]
    ideal = [r for r in rows[1:] if r["condition"] == "ideal"]
    assert len(ideal) == 1 and ideal[0]["seeds_rand"] == "20000–20000 (report)"
    held = [r for r in rows if "n_held" in r]
    assert len(held) == 1 and (held[0]["condition"], held[0]["config"]) == ("field", "all")
    assert held[0]["n_held"] == 2 and held[0]["seeds_held"] == "5000–5001 (held-out)"
    out = capsys.readouterr().out
    assert "## held-out check" in out and "| rand seeds | n rand |" in out


def test_reproduce_tractor_trailer_main(tmp_path, capsys):
    from scripts import reproduce_tractor_trailer as ttr

    summary = ttr.main(["--out", str(tmp_path), "--no-figures", "--courses", "1"])
    assert len(summary["scenarios"]) == 10 and summary["courses"][0]["episodes"] == 1
    assert not any(r["collision"] for r in summary["scenarios"] if r["steering"] == "multi")
    out = capsys.readouterr().out
    assert "turn MSTTR+multi-CBF I" in out and "-+-" in out
    assert json.loads((tmp_path / "summary.json").read_text())["figures"] == []


def test_tractor_trailer_figures(tmp_path):
    from scripts import reproduce_tractor_trailer as ttr

    ep = ttr.run_episode("turn", "turn", "single")
    files = ttr.figures(ep, tmp_path)
    assert len(files) == 2 and all(Path(f).stat().st_size > 0 for f in files)


@pytest.mark.parametrize(
    "argv",
    [
        ["--only", "suspension", "--seeds", "1", "--suspension-duration-s", "0.1"],
        ["--only", "switching", "--seeds", "1"],
        ["--only", "highway", "--highway-seeds", "1", "--highway-duration-s", "1.0"],
    ],
    ids=["suspension", "switching", "highway"],
)
def test_reproduce_suite_main(tmp_path, capsys, argv):
    if "highway" in argv:
        pytest.importorskip("highway_env")
    from scripts import reproduce_suite

    results = reproduce_suite.main([*argv, "--out", str(tmp_path)])
    section = argv[1]
    assert list(results) == [section] and results[section]
    assert "| scenario |" in capsys.readouterr().out or section == "highway"
    assert json.loads((tmp_path / "results.json").read_text())[section]


def test_scripts_run_as_modules_from_the_repo_root():
    done = subprocess.run(
        [sys.executable, "-m", "scripts.reproduce_suite", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--suspension-duration-s" in done.stdout


def test_reproduce_learning_runs_every_method_on_a_short_budget(tmp_path):
    from scripts import reproduce_learning

    argv = ["--out", str(tmp_path), "--episodes", "1", "--data-episodes", "1", "--curve-episodes", "1"]
    argv += ["--settings", "acc", "--policies", "max", "--duration-s", "4", "--first-seed", "100000"]
    summary = reproduce_learning.main(argv)
    rows = summary["ACC-v2"]
    assert set(rows) == {"nominal", "robust", "gp_socp", "oracle"}
    assert rows["oracle"]["violating_episodes"] == 0 and rows["robust"]["mean_excess_intervention"] > 0
    assert rows["gp_socp"]["violating_episodes"] == 0 and rows["oracle"]["mean_excess_intervention"] == 0.0
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["ACC-v2"]["gp_socp"]["by_policy"]["max"]["episodes"] == 1
    assert (tmp_path / "ACC-v2_h.png").stat().st_size > 0 and (tmp_path / "ACC-v2_residual.png").exists()
    # the coverage column: the learned shield's bound on its own 200 evaluation steps, both rows
    cov = saved["ACC-v2"]["gp_socp"]["by_policy"]["max"]
    assert 0.0 <= cov["coverage"] <= 1.0 and cov["coverage_rows"] == 2 * 200 and cov["beta"] == 2.326
    assert "coverage" not in saved["ACC-v2"]["oracle"]


def test_reproduce_learning_residual_targets_leave_the_sampled_data_margin_to_the_shield():
    """The GP's residual targets are measured against the env's model without its margin μ (so the GP
    cannot learn μ away as residual), while the shield keeps the env's model with μ; the model of
    ``--no-margin-free-targets`` is the shield's own."""
    import gymnasium as gym
    import numpy as np

    from scripts import reproduce_learning as rl

    setting = rl.SETTINGS["acc"]
    base = gym.make(setting.env_id, **setting.env_kwargs).unwrapped
    free = rl.target_model(setting, rl.Args())
    assert free is not None and rl.target_model(setting, rl.Args(margin_free_targets=False)) is None
    assert rl.target_model(rl.SETTINGS["suspension"], rl.Args()) is None  # no margin in that model
    x, p = np.array([0.0, 22.0, 60.0]), np.array([14.0])
    f_free, g_free = free.dynamics(x, p)
    f_env, g_env = base.safety_model.dynamics(x, p)
    np.testing.assert_allclose(f_free - f_env, [0.0, 0.0, base.sampled_data_mu], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(g_free, g_env)


@pytest.mark.parametrize("missing", ["ray", "ray.tune"])
def test_tune_shield_names_the_tune_extra_when_tune_is_missing(monkeypatch, missing):
    """Without Ray (or without its Tune part) the sweep says which extra to install, before any work."""
    from scripts import tune_shield

    monkeypatch.setitem(sys.modules, missing, None)  # makes `import <missing>` raise ImportError
    ray = sys.modules.get("ray")
    if ray is not None:  # `from ray import tune` reads the attribute before sys.modules
        monkeypatch.delattr(ray, "tune", raising=False)
    message = r"scripts\.tune_shield needs Ray Tune .*pip install -e '\.\[tune\]'"
    with pytest.raises(ImportError, match=message):
        tune_shield.sweep(tune_shield.TuneConfig())


def test_reproduce_learning_acc_baselines_carry_the_envs_sampled_data_margin():
    """The oracle and every robust vertex model defend the same sampled-data margin μ as the env's own
    shield model (which the nominal, GP and MVGP shields wrap): with ``∂h/∂z = 1`` for headway and
    braking, μ lowers each row's ``b`` by exactly μ against the same dynamics without it."""
    import gymnasium as gym
    import numpy as np

    from safe_envs.acc.model import acc_safety_model
    from safe_envs.acc.params import ACCParams
    from scripts import reproduce_learning as rl

    setting = rl.SETTINGS["acc"]
    env = gym.make(setting.env_id, **setting.env_kwargs)
    base = env.unwrapped
    mu, P = base.sampled_data_mu, base.params
    assert mu > 0.05  # 0.082 m/s at the defaults (safe_envs.acc.ACCEnv)
    x, p = np.array([0.0, 22.0, 60.0]), np.array([14.0])

    def rows(mass: float, friction: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
        q = ACCParams(mass=P.mass * mass, f0=P.f0 * friction, f1=P.f1 * friction, f2=P.f2 * friction)
        c = acc_safety_model(q, ("headway", "braking"), 5.0, (1.0, 1.0), base.action_scale, margin=margin)
        out = c.constraints(x, p)
        return out.A, out.b

    def same(model: object, mass: float, friction: float, margin: float) -> bool:
        c = model.constraints(x, p)  # type: ignore[attr-defined]
        A, b = rows(mass, friction, margin)
        return bool(np.allclose(c.A, A, rtol=0, atol=1e-12) and np.allclose(c.b, b, rtol=0, atol=1e-9))

    assert same(base.safety_model, 1.0, 1.0, mu)  # the env's shield model: the nominal dynamics and μ
    assert same(setting.oracle(env), 1.3, 3.0, mu) and not same(setting.oracle(env), 1.3, 3.0, 0.0)
    vertices = setting.vertices(env)
    assert len(vertices) == 4
    for mass in (1.0, 1.5):
        for friction in (1.0, 4.0):
            assert sum(same(v, mass, friction, mu) for v in vertices) == 1, (mass, friction)
            assert not any(same(v, mass, friction, 0.0) for v in vertices), (mass, friction)
    _, b0 = rows(1.3, 3.0, 0.0)
    np.testing.assert_allclose(setting.oracle(env).constraints(x, p).b, b0 - mu, rtol=0, atol=1e-9)


def test_reproduce_learning_the_documented_mvgp_command_produces_both_rows(tmp_path, capsys):
    """The command quoted in docs/learning_switching.md for the MVGP table names both methods, and the
    script run with it (budgets cut to one episode) prints and writes an ``mvgp_margin`` row."""
    import shlex

    from safe_envs.evaluation.config import parse_config
    from scripts import reproduce_learning as rl

    text = (Path(__file__).parents[2] / "docs" / "learning_switching.md").read_text()
    lines = [ln.strip() for ln in text.splitlines() if "scripts.reproduce_learning" in ln and "mvgp" in ln]
    assert len(lines) == 1, lines
    argv = shlex.split(lines[0])[3:]  # after "python -m scripts.reproduce_learning"
    args = parse_config(rl.Args, argv)
    assert args.methods.split(",") == ["mvgp", "mvgp_margin"] and args.settings == "acc"
    short = ["--episodes", "1", "--data-episodes", "1", "--duration-s", "4", "--policies", "max"]
    summary = rl.main([*argv, *short, "--out", str(tmp_path), "--no-figures"])
    rows = summary["ACC-v2"]
    assert set(rows) == {"mvgp", "mvgp_margin"}
    for row in rows.values():
        assert row["by_policy"]["max"]["episodes"] == 1 and row["mean_excess_intervention"] >= 0.0
    out = capsys.readouterr().out
    assert "mvgp_margin max: " in out and "min h " in out and " ms" in out
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert set(saved["ACC-v2"]) == {"mvgp", "mvgp_margin"}
