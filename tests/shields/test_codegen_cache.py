"""The compiled-code cache heals itself: damaged entries are never loaded, they are recompiled.

Each test runs a fresh Python process (a mapped truncated library kills its process with SIGBUS) on
its own copy of one pre-filled cache (``SAFE_ENVS_CACHE``), damages it, and checks that the process
survives, evaluates natively with the original rows (or falls back to the interpreter with the
true cause when compiling is impossible), and warns with that cause.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import shields

ROOT = Path(shields.__file__).resolve().parents[1]

# builds two tiny models; `prelude` runs first (to emulate a read-only cache)
SCRIPT = """
import json, sys, warnings
import numpy as np
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import shields.codegen as codegen
    {prelude}
    from shields import Barrier, ControlAffineModel, SafetyModel
    def build(name, gain):
        m = ControlAffineModel(name, 2, 1, f=lambda x, p: [x[1], 0], g=lambda x, p: [[0], [1]],
                               u_low=[-1], u_high=[1])
        return SafetyModel(m, [Barrier("wall", lambda x, p: 1 - x[0], [gain, 3.0])], name=name)
    probe, other = build("cache_probe", 2.0), build("cache_other", 5.0)
    out = probe.evaluate(np.array([0.25, 0.5])).tolist() + other.evaluate(np.array([0.0, 1.0])).tolist()
print(json.dumps({{"backend": [probe.codegen, other.codegen], "out": out,
                  "warnings": [str(w.message) for w in caught]}}))
"""


def run(cache: Path, prelude: str = "pass", **env: str) -> dict:
    environ = {**os.environ, "SAFE_ENVS_CACHE": str(cache), "OMP_NUM_THREADS": "1", **env}
    environ.pop("SAFE_ENVS_CODEGEN", None)
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT.format(prelude=prelude)],
        capture_output=True,
        text=True,
        env=environ,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, f"the process died (exit status {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def library(cache: Path, name: str = "cache_probe") -> Path:
    (lib,) = cache.glob(f"{name}_cbf_*.so")
    return lib


@pytest.fixture(scope="module")
def filled(tmp_path_factory) -> tuple[Path, dict]:
    cache = tmp_path_factory.mktemp("filled")
    ref = run(cache)
    assert ref["backend"] == ["native", "native"]
    return cache, ref


@pytest.fixture()
def cache(filled, tmp_path) -> Path:
    copy = tmp_path / "cache"
    shutil.copytree(filled[0], copy)
    return copy


def fake_compiler(tmp_path: Path, body: str) -> str:
    cc = tmp_path / "fake-cc"
    cc.write_text(f"#!/bin/sh\n{body}\n")
    cc.chmod(cc.stat().st_mode | stat.S_IXUSR)
    return str(cc)


def assert_repaired(cache: Path, ref: dict, why: str) -> None:
    got = run(cache)
    assert got["backend"] == ["native", "native"] and got["out"] == ref["out"]
    assert any("failed verification" in w and why in w for w in got["warnings"]), got["warnings"]
    again = run(cache)  # the repair is itself cached: the next process loads it silently
    assert again["out"] == ref["out"] and again["warnings"] == []


@pytest.mark.parametrize("fraction", [0.1, 0.5])
def test_truncated_library_is_recompiled_not_mapped(cache, filled, fraction):
    lib = library(cache)
    os.truncate(lib, int(lib.stat().st_size * fraction))
    assert_repaired(cache, filled[1], "size")


def test_empty_library_is_recompiled(cache, filled):
    os.truncate(library(cache), 0)
    assert_repaired(cache, filled[1], "size")


def test_garbage_library_is_recompiled(cache, filled):
    lib = library(cache)
    lib.write_bytes(os.urandom(lib.stat().st_size))
    assert_repaired(cache, filled[1], "SHA-256")


def test_directory_in_place_of_library_is_recompiled(cache, filled):
    lib = library(cache)
    lib.unlink()
    lib.mkdir()
    assert_repaired(cache, filled[1], "not a regular file")


def test_wrong_library_is_recompiled(cache, filled):
    shutil.copyfile(library(cache, "cache_other"), library(cache))
    assert_repaired(cache, filled[1], "SHA-256")


def test_wrong_library_with_matching_record_is_recompiled(cache, filled):
    # even a consistent record cannot make a library without the expected symbol load
    lib, other = library(cache), library(cache, "cache_other")
    shutil.copyfile(other, lib)
    shutil.copyfile(other.with_name(other.name + ".json"), lib.with_name(lib.name + ".json"))
    got = run(cache)
    assert got["backend"] == ["native", "native"] and got["out"] == filled[1]["out"]
    assert any("loading the compiled cache_probe" in w and "recompiled" in w for w in got["warnings"])
    assert run(cache)["warnings"] == []


QP_SCRIPT = """
import json, warnings
import numpy as np
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    from shields.backends.native import native_qp
    qp = native_qp()
    z, flag, _ = qp.solve(np.eye(1), np.array([-2.0]), np.array([[1.0]]), np.array([1.0]),
                          np.array([-5.0]), np.array([5.0]))
print(json.dumps({"z": z.tolist(), "flag": flag, "warnings": [str(w.message) for w in caught]}))
"""


def test_qp_library_replaced_by_another_library_with_matching_record_is_recompiled(cache, filled):
    """The C QP solver heals from the fault the constraint libraries heal from: a cached ``se_qp`` that
    verifies but lacks ``se_qp_solve`` (another library with its own record) is recompiled, not loaded
    until the first solve crashes every later process with ``undefined symbol``."""
    environ = {**os.environ, "SAFE_ENVS_CACHE": str(cache), "OMP_NUM_THREADS": "1"}
    environ.pop("SAFE_ENVS_CODEGEN", None)

    def solve() -> dict:
        proc = subprocess.run(
            [sys.executable, "-c", QP_SCRIPT],
            capture_output=True,
            text=True,
            env=environ,
            cwd=ROOT,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    ref = solve()  # min (z - 2)^2 / 2 s.t. z <= 1
    assert ref["z"] == pytest.approx([1.0]) and ref["flag"] == 0
    (qp_lib,) = cache.glob("se_qp_*.so")
    other = library(cache, "cache_other")
    shutil.copyfile(other, qp_lib)
    shutil.copyfile(other.with_name(other.name + ".json"), qp_lib.with_name(qp_lib.name + ".json"))
    got = solve()
    assert got["z"] == ref["z"] and got["flag"] == 0
    assert any("loading the compiled se_qp" in w and "recompiled" in w for w in got["warnings"]), got
    assert solve()["warnings"] == []


def test_damaged_record_is_recompiled(cache, filled):
    lib = library(cache)
    lib.with_name(lib.name + ".json").write_text("{not json")
    assert_repaired(cache, filled[1], "damaged")


def test_compiler_that_writes_nothing_falls_back_with_the_cause(tmp_path):
    got = run(tmp_path / "empty", CC=fake_compiler(tmp_path, "exit 0"))
    assert got["backend"] == ["casadi", "casadi"]
    assert any("exited 0 but wrote no library" in w for w in got["warnings"]), got["warnings"]
    assert not any("no C compiler" in w for w in got["warnings"])


def test_failing_compiler_reports_its_exit_status_and_stderr(tmp_path):
    got = run(tmp_path / "empty", CC=fake_compiler(tmp_path, "echo 'fatal: out of disk' >&2; exit 3"))
    assert got["backend"] == ["casadi", "casadi"]
    assert any("exit status 3" in w and "out of disk" in w for w in got["warnings"]), got["warnings"]
    assert not any("no C compiler" in w for w in got["warnings"])


def test_missing_compiler_is_named(tmp_path):
    got = run(tmp_path / "empty", CC="/nonexistent/cc")
    assert got["backend"] == ["casadi", "casadi"]
    assert any("no C compiler found" in w and "/nonexistent/cc" in w for w in got["warnings"])


# The tests run as root in CI, where permission bits do not stop writes; a read-only cache is emulated
# by replacing codegen's writability probe (`_is_writable`, which a read-only mount fails even for root).
READ_ONLY = "codegen._is_writable = lambda directory: 'read-only file system (emulated)'"


@pytest.mark.parametrize("cc", [None, "/nonexistent/cc"])
def test_read_only_valid_cache_is_used(cache, filled, cc):
    before = sorted(p.name for p in cache.iterdir())
    got = run(cache, READ_ONLY, **({"CC": cc} if cc else {}))
    assert got["backend"] == ["native", "native"] and got["out"] == filled[1]["out"]
    assert got["warnings"] == []
    assert sorted(p.name for p in cache.iterdir()) == before


def test_read_only_damaged_cache_compiles_into_a_private_directory(cache, filled):
    os.truncate(library(cache), 100)
    got = run(cache, READ_ONLY)
    assert got["backend"] == ["native", "native"] and got["out"] == filled[1]["out"]
    assert any("is not writable (read-only file system (emulated))" in w for w in got["warnings"])
    assert any("failed verification" in w for w in got["warnings"])


def test_unwritable_cache_path_says_so(tmp_path, filled):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    got = run(blocker / "cache")  # below a regular file: no one, root included, can create it
    assert got["backend"] == ["native", "native"] and got["out"] == filled[1]["out"]
    assert any("is not writable" in w for w in got["warnings"]), got["warnings"]
    assert not any("no C compiler" in w for w in got["warnings"])


def test_verified_library_that_does_not_load_is_marked_and_recompiled(cache, filled):
    lib = library(cache)
    data = b"\x7fELF" + os.urandom(4000)
    lib.write_bytes(data)
    import hashlib

    record = {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    lib.with_name(lib.name + ".json").write_text(json.dumps(record))
    got = run(cache)
    assert got["backend"] == ["native", "native"] and got["out"] == filled[1]["out"]
    warned = got["warnings"]
    assert any("loading the compiled cache_probe" in w and "failed" in w for w in warned), warned
    assert "bad" in json.loads(lib.with_name(lib.name + ".json").read_text())
    assert run(cache)["warnings"] == []
