"""Compile C code once per machine and call it with microsecond overhead: one compile path for all.

:func:`load_library` is the single way C reaches this package: the constraint functions below
(:class:`NativeFunction`) and the QP solver of :mod:`shields.backends.native` (whose source ships as
package data under ``shields/c/``, read with :func:`package_source`) both go through it.

CasADi's own Python call costs tens of µs per evaluation (argument conversion through SWIG: 47–195 µs
on the five problems of ``safe-envs-bench --sections shield``, its ``build µs`` column with
``SAFE_ENVS_CODEGEN=0``, on the 2-core machine shared with other jobs), which is more than a whole QP
solve. We therefore generate C code for each constraint function, append a small batch loop, compile
it once with the system C compiler (``$CC`` or ``cc``) and call it through :mod:`ctypes` on
preallocated buffers (1.6–2.3 µs in the same column of the compiled run, back to back).

**The cache.** Compiled libraries live in ``$SAFE_ENVS_CACHE`` (default ``~/.cache/safe_envs``) as
``<name>_<hash>.so``, the hash covering the source, the platform and the CasADi version, so a model
compiles once per machine. The cache heals itself:

* a library is compiled into a temporary file in the cache directory, checked to exist and be
  non-empty, flushed (``fsync``) and only then named (a hard link, or ``os.replace`` where the file
  system has none); ``<library>.json`` beside it, written atomically after it, records its size and
  SHA-256;
* size and hash are checked against that record *before* ``ctypes.CDLL`` maps a library (a mapped
  truncated file kills the process with ``SIGBUS``); a library without a valid record is never loaded;
* when verification or loading fails, the code is recompiled into a fresh name
  ``<name>_<hash>.<pid>-<random>.so`` (a file another process may have mapped is never written to);
  a library that verifies but will not load has its record marked bad;
* a cache directory that cannot be written is still read; new code then goes to a per-process
  temporary directory, removed at exit.

Every failure warns with its true cause (no compiler, the compiler's exit status and ``stderr``, a
compiler that wrote nothing, a cache that is not writable, a library that failed verification). Only
when compiling is impossible, or with ``SAFE_ENVS_CODEGEN=0``, do the constraint functions run in the
CasADi virtual machine (results identical, several times slower: docs/shields.md §3 gives the measured
ratio and its command) and is the ``"native"`` QP backend unavailable (``"auto"`` then picks daqp).

**Concurrency.** Loading and compiling hold a process-wide lock; across processes the atomic names
above keep the cache consistent. A :class:`NativeFunction` may be shared by any number of threads: its
compiled code keeps no state, and the input, output and work buffers it hands to C (which runs with
the GIL released) are per thread (:class:`threading.local`). The buffer ``__call__`` returns is reused
by the next call in the same thread only.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import importlib.resources
import json
import os
import secrets
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["NativeFunction", "cache_dir", "compile_library", "load_library", "package_source"]

_LOCK = threading.RLock()
_WARNED: set[str] = set()
_PROCESS_DIR: Path | None = None
#: Why the last :func:`compile_library` / :func:`load_library` call returned ``None`` (for messages).
_last_failure = ""
#: Why a library without a record (from an older version) is not loaded; recompiled without a warning.
_NO_RECORD = "it has no record"

_BATCH_WRAPPER = r"""
#include <stddef.h>
CASADI_SYMBOL_EXPORT int {name}_batch(long long n_batch, const casadi_real* x, const casadi_real* p,
                                      casadi_real* out, casadi_real* w) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_int iw[{sz_iw}];
  long long i;
  int flag = 0;
  for (i = 0; i < n_batch; ++i) {{
    arg[0] = x + i * {nx};
    arg[1] = {p_expr};
    res[0] = out + i * {nout};
    flag |= {name}(arg, res, iw, w, 0);
  }}
  return flag;
}}
"""


class _CompileError(Exception):
    """Compiling is impossible here; the message is the true cause."""


def _warn(message: str) -> None:
    """Warn once per process and message (a model built many times warns once)."""
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def cache_dir() -> Path:
    """Directory for compiled constraint libraries (``$SAFE_ENVS_CACHE`` or ``~/.cache/safe_envs``)."""
    root = os.environ.get("SAFE_ENVS_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "safe_envs"


def package_source(filename: str) -> str:
    """The text of the C file ``shields/c/<filename>`` shipped with the package (importlib.resources)."""
    return importlib.resources.files("shields").joinpath("c", filename).read_text(encoding="utf-8")


def _compiler() -> str:
    """Full path of ``$CC`` (default ``cc``); raises :class:`_CompileError` if it is not found."""
    cc = os.environ.get("CC", "cc")
    found = shutil.which(cc)
    if found is None:
        raise _CompileError(f"no C compiler found (CC={cc!r} is not on PATH; set CC or install gcc/clang)")
    return found


def _is_writable(directory: Path) -> str | None:
    """``None`` if files can be created in ``directory`` (made if missing), else the reason.

    Tries to create a file, which a read-only file system refuses even to root (``os.access`` would not).
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".probe-")
    except OSError as exc:
        return f"{type(exc).__name__}: {exc.strerror or exc}"
    os.close(fd)
    os.unlink(probe)
    return None


def _process_dir() -> Path:
    """A private temporary directory for this process, removed at exit."""
    global _PROCESS_DIR
    if _PROCESS_DIR is None:
        try:
            _PROCESS_DIR = Path(tempfile.mkdtemp(prefix=f"safe_envs_{os.getpid()}_"))
        except OSError as exc:
            raise _CompileError(f"no writable directory for compiled code ({exc})") from exc
        atexit.register(shutil.rmtree, _PROCESS_DIR, True)
    return _PROCESS_DIR


def _record_path(lib: Path) -> Path:
    return lib.with_name(lib.name + ".json")  # the size and SHA-256 of ``lib``


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _verify(lib: Path) -> str | None:
    """``None`` if ``lib`` is a regular file whose size and SHA-256 match its record, else why not."""
    try:
        st = os.stat(lib)
    except OSError as exc:
        return f"cannot stat it ({exc.strerror})"
    if not stat.S_ISREG(st.st_mode):
        return "it is not a regular file"
    try:
        text = _record_path(lib).read_text(encoding="utf-8")
    except FileNotFoundError:
        return _NO_RECORD
    except OSError as exc:
        return f"cannot read its record ({exc.strerror})"
    try:
        record = json.loads(text)
        size, sha = int(record["size"]), str(record["sha256"])
    except (ValueError, KeyError, TypeError):
        return f"its record {_record_path(lib).name} is damaged"
    if record.get("bad"):
        return f"it failed to load before ({record['bad']})"
    if st.st_size != size:
        return f"its size is {st.st_size} bytes, {size} recorded"
    try:
        actual = _sha256(lib)
    except OSError as exc:
        return f"cannot read it ({exc.strerror})"
    return None if actual == sha else "its SHA-256 differs from the recorded one"


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory, fsync, rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _candidates(directory: Path, stem: str) -> list[Path]:
    """The library's canonical file, then fresh copies from earlier repairs (newest name first)."""
    try:
        fresh = sorted(directory.glob(f"{stem}.*.so"), key=lambda p: os.path.getmtime(p), reverse=True)
    except OSError:
        fresh = []  # unreadable, or a copy vanished while sorting: the canonical file only
    return [directory / f"{stem}.so", *fresh]


def _compile(source: str, name: str, stem: str, cc: str, directory: Path) -> Path:
    """Compile ``source`` in ``directory`` under a name no other file has; return the verified path."""
    try:
        work = Path(tempfile.mkdtemp(dir=directory, prefix=f".{stem}."))
    except OSError as exc:
        raise _CompileError(f"cannot create a build directory in {directory} ({exc})") from exc
    try:
        src = work / f"{name}.c"
        src.write_text(source)
        out = work / "lib.so"
        cmd = [cc, "-O2", "-fPIC", "-shared", "-o", str(out), str(src), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as exc:
            raise _CompileError(f"running the C compiler {cc} failed ({exc})") from exc
        if proc.returncode != 0:
            raise _CompileError(
                f"compiling {name} with {cc} failed (exit status {proc.returncode}): "
                f"{proc.stderr.strip()[:300]}"
            )
        if not out.is_file() or out.stat().st_size == 0:
            raise _CompileError(f"the C compiler {cc} exited 0 but wrote no library for {name}")
        with open(out, "rb") as fh:
            os.fsync(fh.fileno())
        size, sha = out.stat().st_size, _sha256(out)
        target = directory / f"{stem}.so"
        if os.path.lexists(target):
            target = directory / f"{stem}.{os.getpid()}-{secrets.token_hex(4)}.so"
        _record_path(target).unlink(missing_ok=True)  # a stale record of a deleted library
        try:
            os.link(out, target)  # never replaces a file another process may have mapped
        except FileExistsError:
            target = directory / f"{stem}.{os.getpid()}-{secrets.token_hex(4)}.so"
            os.link(out, target)
        except OSError:  # no hard links on this file system
            os.replace(out, target)
        _write_atomic(_record_path(target), json.dumps({"size": size, "sha256": sha}).encode())
        return target
    except OSError as exc:
        raise _CompileError(f"writing the compiled {name} into {directory} failed ({exc})") from exc
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _build(source: str, name: str, stem: str) -> Path:
    """Compile into the cache directory, or a per-process directory when the cache is not writable."""
    cc = _compiler()
    directory = cache_dir()
    why = _is_writable(directory)
    if why is not None:
        directory = _process_dir()
        _warn(
            f"the cache directory {cache_dir()} is not writable ({why}); compiled code goes to "
            f"{directory}, removed at exit (set SAFE_ENVS_CACHE to a writable directory)"
        )
    return _compile(source, name, stem, cc, directory)


def _stem(source: str, name: str) -> str:
    key = source + sys.platform + str(getattr(ca, "__version__", ""))
    return f"{name}_{hashlib.sha256(key.encode()).hexdigest()[:20]}"


def compile_library(source: str, name: str) -> Path | None:
    """Path of a verified compiled ``source``: from the cache if an entry verifies, else compiled now.

    The compiler is ``$CC`` or ``cc``, with ``-O2 -fPIC -shared ... -lm``. Returns ``None`` (with a
    warning giving the cause) when compiling is impossible, and without one under
    ``SAFE_ENVS_CODEGEN=0``. See the module docstring for the cache layout and its repairs.
    """
    global _last_failure
    if os.environ.get("SAFE_ENVS_CODEGEN", "1") == "0":
        _last_failure = "compiled code is disabled (SAFE_ENVS_CODEGEN=0)"
        return None
    stem = _stem(source, name)
    with _LOCK:
        failures = []
        for directory in (cache_dir(), _PROCESS_DIR):
            if directory is None:
                continue
            for lib in _candidates(directory, stem):
                why = _verify(lib)
                if why is None:
                    return lib
                if why != _NO_RECORD and os.path.lexists(lib):
                    failures.append(f"{lib} ({why})")
        try:
            built = _build(source, name, stem)
        except _CompileError as exc:
            _last_failure = str(exc)
            _warn(f"{exc}; {name} runs uncompiled")
            return None
        if failures:
            _warn(f"cached library failed verification: {'; '.join(failures)}; recompiled into {built}")
        return built


def load_library(source: str, name: str, *, symbols: Sequence[str] = ()) -> ctypes.CDLL | None:
    """Compile ``source`` (see :func:`compile_library`) and load it with ctypes.

    A library that verifies but does not load, or lacks one of ``symbols``, is marked bad and
    recompiled into a fresh file once. Returns ``None`` (callers then use their pure-Python fallback)
    when compiling is impossible or the fresh library does not load either, with a warning.
    """
    global _last_failure
    if (path := compile_library(source, name)) is None:
        return None
    with _LOCK:
        for attempt in (0, 1):
            try:
                lib = ctypes.CDLL(str(path))
                for symbol in symbols:
                    getattr(lib, symbol)
                return lib
            except (OSError, AttributeError) as exc:
                why = f"{type(exc).__name__}: {exc}"
            bad = {"size": -1, "sha256": "", "bad": why}
            try:
                _write_atomic(_record_path(path), json.dumps(bad).encode())
            except OSError:
                pass  # a read-only cache: this process recompiles anyway
            if attempt == 0:
                try:
                    path = _build(source, name, _stem(source, name))
                except _CompileError as exc:
                    why = f"{why}; {exc}"
                    break
                _warn(f"loading the compiled {name} failed ({why}); recompiled into {path}")
        _last_failure = f"loading the compiled {name} failed ({why})"
        _warn(f"{_last_failure}; {name} runs uncompiled")
        return None


class NativeFunction:
    """A CasADi function ``(x, p) -> out`` (one dense column output) evaluated natively.

    ``__call__(x, p)`` evaluates one point into this thread's reused buffer and returns it: copy it if
    you keep it past the next call in the same thread (other threads have their own). ``batch(X, P)``
    evaluates ``N`` points and returns a new ``(N, n_out)`` array. Neither checks its inputs beyond
    their length. Pickling carries the CasADi function; the library is loaded again on unpickling.
    """

    @property
    def backend(self) -> str:
        """Deprecated alias of :attr:`codegen` (``"native"`` or ``"casadi"``)."""
        warnings.warn(
            "NativeFunction.backend is deprecated; use NativeFunction.codegen",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.codegen

    def __init__(self, function: ca.Function, name: str) -> None:
        if function.n_in() != 2 or function.n_out() != 1:
            raise ValueError("NativeFunction needs a CasADi function (x, p) -> out")
        self.name = name
        self.nx = int(function.size1_in(0))
        self.np = int(function.size1_in(1))
        self.nout = int(function.size1_out(0))
        self._function = function
        #: floats of the work vector one evaluation needs (CasADi ``sz_w``, at least 1)
        self.work_size = max(int(function.sz_w()), 1)
        self._local = threading.local()
        self._lib: ctypes.CDLL | None = None
        #: the compiled batch entry point ``(n, x, p, out, w) -> int`` (ctypes, argtypes set), ``None``
        #: when ``codegen == "casadi"`` (callers that pass ready ctypes values may call it directly)
        self.c_function: Any = None
        #: the code-generation mode: ``"native"`` (compiled C) or ``"casadi"`` (interpreter fallback)
        self.codegen = "casadi"
        symbol = f"{function.name()}_batch"
        lib = load_library(self._source(), name, symbols=(symbol,))
        if lib is not None:
            fn = getattr(lib, symbol)
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_longlong] + [ctypes.c_void_p] * 4
            self._lib = lib
            self.c_function = fn
            self.codegen = "native"
        else:
            _warn(
                f"{_last_failure}: constraint functions run in CasADi's interpreter, tens of times slower "
                "per call (results identical; see docs/shields.md, section 3)"
            )

    def __getstate__(self) -> dict:
        return {"function": self._function, "name": self.name}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["function"], state["name"])  # type: ignore[misc]

    def _buffers(self) -> tuple:
        """This thread's ``(x, p, out, x_ptr, p_ptr, out_ptr, w_ptr, w)`` (views of exact length)."""
        x, p = np.zeros(max(self.nx, 1)), np.zeros(max(self.np, 1))
        out, w = np.zeros(max(self.nout, 1)), np.zeros(self.work_size)
        views = (x[: self.nx], p[: self.np], out[: self.nout])
        self._local.buf = (*views, x.ctypes.data, p.ctypes.data, out.ctypes.data, w.ctypes.data, w)
        return self._local.buf

    def _source(self) -> str:
        cg = ca.CodeGenerator(self.name, {"with_header": False, "casadi_real": "double"})
        cg.add(self._function.expand() if not self._function.is_a("SXFunction") else self._function)
        code = cg.dump()
        fn = self._function
        code += _BATCH_WRAPPER.format(
            name=fn.name(),
            sz_arg=max(int(fn.sz_arg()), 2),
            sz_res=max(int(fn.sz_res()), 1),
            sz_iw=max(int(fn.sz_iw()), 1),
            nx=self.nx,
            p_expr=f"p + i * {self.np}" if self.np else "p",
            nout=self.nout,
        )
        return code

    def __call__(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        try:
            bx, bp, out, xp, pp, op, wp, _ = self._local.buf
        except AttributeError:
            bx, bp, out, xp, pp, op, wp, _ = self._buffers()
        if len(x) != self.nx:
            raise ValueError(f"{self.name}: x must have {self.nx} entries, got {len(x)}")
        bx[...] = x
        if self.np:
            if len(p) != self.np:
                raise ValueError(f"{self.name}: p must have {self.np} entries, got {len(p)}")
            bp[...] = p
        if self._lib is not None:
            self.c_function(1, xp, pp, op, wp)
            return out
        res = self._function(bx, bp if self.np else np.zeros(0))
        out[...] = np.asarray(res).reshape(-1)
        return out

    def batch(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Evaluate at ``N`` points: ``x`` of shape ``(N, nx)``, ``p`` of shape ``(N, np)``."""
        x = np.ascontiguousarray(x, dtype=float)
        n = x.shape[0]
        p = np.ascontiguousarray(p, dtype=float).reshape(n, self.np) if self.np else np.zeros(1)
        out = np.empty((n, self.nout))
        if self._lib is not None:
            if n:
                try:
                    w = self._local.buf[7]
                except AttributeError:
                    w = self._buffers()[7]
                self.c_function(n, x.ctypes.data, p.ctypes.data, out.ctypes.data, w.ctypes.data)
            return out
        mapped = self._function.map(n, "serial")
        res = mapped(x.T, p.T if self.np else np.zeros((0, n)))
        return np.asarray(res).T.reshape(n, self.nout)
