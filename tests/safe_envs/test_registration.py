"""Every ``safe_envs/...`` id resolves in a fresh interpreter with no ``import safe_envs``.

Gymnasium 0.29 calls the ``gymnasium.envs`` entry point on ``import gymnasium``; Gymnasium 1.x has no plugin
loader, so the installed start-up hook (``_safe_envs_gymnasium_plugin``) registers the ids right after
``gymnasium`` is imported. Each check runs a new interpreter from an empty directory, so nothing but the
installed package can register them.
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import pytest

from shields._compat import GYMNASIUM_1

PTH = "safe_envs_gymnasium_plugin.pth"


def _run(code: str, cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SAFE_ENVS_NO_GYMNASIUM_HOOK")}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=cwd,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_an_id_resolves_without_import(tmp_path):
    code = """
        import gymnasium as gym
        env = gym.make("safe_envs/ACCShielded-v2", duration_s=1.0)
        env.reset(seed=0)
        print(type(env.unwrapped).__name__, gym.make("safe_envs/QuadrotorVIO-v2").spec.id)
    """
    out = _run(code, tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["ACCEnv", "safe_envs/QuadrotorVIO-v2"]


def test_start_up_imports_nothing_heavy(tmp_path):
    """The hook waits for ``import gymnasium``: a plain interpreter loads neither gymnasium nor numpy."""
    out = _run(
        "import sys; print([m for m in ('gymnasium', 'numpy', 'safe_envs') if m in sys.modules])", tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_hook_and_the_entry_point_are_installed():
    eps = metadata.entry_points(group="gymnasium.envs")
    assert [ep.value for ep in eps if ep.name == "safe_envs"] == ["_safe_envs_gymnasium_plugin:register_envs"]
    dirs = [*site.getsitepackages(), site.getusersitepackages()]
    assert any(Path(d, PTH).is_file() for d in dirs), f"{PTH} is in none of {dirs}: reinstall the package"


@pytest.mark.skipif(GYMNASIUM_1, reason="Gymnasium 1.x has no plugin loader (the start-up hook covers it)")
def test_the_entry_point_alone_registers_on_gymnasium_0_29(tmp_path):
    out = _run(
        "import gymnasium as gym; print(gym.spec('safe_envs/ACC-v2').id)",
        tmp_path,
        SAFE_ENVS_NO_GYMNASIUM_HOOK="1",
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "safe_envs/ACC-v2"


def test_a_broken_registration_warns_and_leaves_gymnasium_working(tmp_path):
    """A failing registration must never break ``import gymnasium``: it warns and names the fix."""
    fake = tmp_path / "shadow" / "safe_envs"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "registration.py").write_text("raise RuntimeError('boom')\n")
    code = "import gymnasium as gym; print(gym.spec('CartPole-v1').id)"
    out = _run(code, tmp_path, PYTHONPATH=str(tmp_path / "shadow"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "CartPole-v1"
    assert "could not register its ids" in out.stderr and "import safe_envs" in out.stderr


def test_registering_again_changes_nothing(tmp_path):
    """Hook, entry point and ``import safe_envs`` all register: no id is registered twice (no warning)."""
    code = """
        import warnings
        warnings.simplefilter("error")
        import gymnasium as gym
        n = len(gym.registry)
        import safe_envs
        safe_envs.register_envs()
        assert len(gym.registry) == n, (n, len(gym.registry))
        print(sum(k.startswith("safe_envs/") for k in gym.registry))
    """
    out = _run(code, tmp_path)
    assert out.returncode == 0, out.stderr
    import safe_envs

    assert int(out.stdout) == len(safe_envs.ENV_IDS) + len(safe_envs.SHIELDED_IDS)


@pytest.mark.parametrize(
    "first", ["import safe_envs", "import safe_envs.tools.cli", "import shields", "import gymnasium"]
)
def test_every_import_order_registers_silently(tmp_path, first):
    """Whichever module a program imports first (``safe_envs`` imports gymnasium itself, ``shields``
    does too), the ids end up registered and nothing warns."""
    out = _run(
        f"{first}; import gymnasium as gym; print(gym.spec('safe_envs/ACCShielded-v2').id)",
        tmp_path,
        PYTHONWARNINGS="error",
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "safe_envs/ACCShielded-v2" and out.stderr == ""


def test_import_safe_envs_loads_no_env_or_shield(tmp_path):
    out = _run(
        "import safe_envs, sys; print([m for m in ('shields', 'safe_envs.acc') if m in sys.modules])",
        tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
