"""Native compilation of CasADi Functions for the hot path, with a disk cache and a fallback.

:func:`compiled` takes a ``casadi.Function`` (SX), generates its C code, compiles it with the system
C compiler into a shared library under a cache directory keyed by the hash of the code, and loads it
back with ``casadi.external``. Identical graphs (the same camera, the same n) reuse the library
across processes and sessions, so Monte Carlo workers do not recompile. When no compiler is found,
compilation fails, or ``MNBV_COMPILE=0`` is set, the original (virtual-machine) Function is returned:
results are the same to rounding, only slower. Tests compare both paths.

Environment: ``MNBV_COMPILE`` (``0`` disables), ``MNBV_CACHE_DIR`` (default ``~/.cache/mnbv_opt``),
``CC`` (default ``gcc``, else ``cc``), ``MNBV_CFLAGS`` (default :data:`DEFAULT_CFLAGS`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

import casadi as ca
import numpy as np

_LOCK = threading.Lock()
#: generated C code above this size is not compiled (the virtual machine runs it instead)
MAX_CODE_BYTES = 4_000_000
#: seconds before a compilation is abandoned (its whole process group is killed)
COMPILE_TIMEOUT = 120
_MEMO: dict[str, ca.Function] = {}
_FAILED: set[str] = set()


def compile_enabled() -> bool:
    """Whether native compilation is on (``MNBV_COMPILE`` not ``0``) and a C compiler exists."""
    return os.environ.get("MNBV_COMPILE", "1") != "0" and _compiler() is not None


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return cc
    for cand in ("gcc", "cc", "clang"):
        if shutil.which(cand):
            return cand
    return None


#: default optimization flags (``MNBV_CFLAGS`` overrides them; the flags are part of the cache key).
#: ``-march=native`` (5-15 % faster flow steps here) with ``-ffp-contract=off``: no fused multiply-adds,
#: so every operation rounds as in CasADi's virtual machine and results do not depend on the CPU.
#: No ``-ffast-math``: the graphs rely on IEEE comparisons, inf and NaN. A compiler that rejects
#: the flags gets :data:`FALLBACK_CFLAGS`.
#: ``-fno-semantic-interposition``: CasADi's generated helpers (``casadi_sq``, ``casadi_fmin``, ``casadi_copy``,
#: ...) have external linkage; in a ``-fPIC -shared`` library gcc may not inline them without this
#: flag, so every square and min was a call through the PLT (74 + 25 calls per flow step; with the
#: flag and :func:`_inline_minmax` a flow step is ~2.5x faster, results bit-identical).
DEFAULT_CFLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-semantic-interposition")
FALLBACK_CFLAGS = ("-O2",)


def compile_flags() -> tuple[str, ...]:
    """The optimization flags passed to the C compiler (``MNBV_CFLAGS`` or :data:`DEFAULT_CFLAGS`)."""
    env = os.environ.get("MNBV_CFLAGS")
    return tuple(env.split()) if env else DEFAULT_CFLAGS


_CPU: list = []


def _cpu_signature() -> bytes:
    """The machine and its CPU's feature flags: code built with ``-march=native`` in a shared cache
    directory is only reused on the same kind of CPU."""
    if not _CPU:
        import platform

        sig = platform.machine()
        try:
            with open("/proc/cpuinfo") as fh:
                for line in fh:
                    if line.startswith(("flags", "Features", "model name")):
                        sig += line
                    if line.strip() == "":
                        break
        except OSError:
            sig += platform.processor()
        _CPU.append(sig.encode())
    return _CPU[0]


def cache_dir() -> Path:
    d = Path(os.environ.get("MNBV_CACHE_DIR", Path.home() / ".cache" / "mnbv_opt"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def compiled(F: ca.Function) -> ca.Function:
    """Return a natively compiled equivalent of ``F`` (same name, inputs, outputs), or ``F`` itself."""
    if not compile_enabled():
        return F
    name = F.name()
    with tempfile.TemporaryDirectory() as tmp:
        cfile = Path(tmp) / f"{name}.c"
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(F)
        cg.generate(tmp + os.sep)
        code = _inline_minmax(cfile.read_bytes())
    flags = compile_flags()
    native = any(f.startswith(("-march=native", "-mcpu=native", "-mtune=native")) for f in flags)
    salt = _compiler().encode() + " ".join(flags).encode() + (_cpu_signature() if native else b"")
    key = hashlib.sha256(code + salt).hexdigest()[:20]
    with _LOCK:
        if key in _MEMO:
            return _MEMO[key]
        if key in _FAILED:
            return F
        lib = cache_dir() / f"{name}_{key}.so"
        failed_marker = lib.with_suffix(".failed")
        if failed_marker.exists():  # an earlier process could not compile this code: do not retry
            _FAILED.add(key)
            return F
        if not lib.exists():
            if len(code) > MAX_CODE_BYTES:  # gcc's time and memory grow fast with huge functions
                _FAILED.add(key)
                return F
            src = cache_dir() / f"{name}_{key}.{os.getpid()}.c"
            src.write_bytes(code)
            tmp_lib = lib.with_suffix(f".{os.getpid()}.tmp.so")
            cmd = [_compiler(), *flags, "-fPIC", "-shared", "-o", str(tmp_lib), str(src), "-lm"]
            try:
                try:
                    _run_compiler(cmd)
                except subprocess.CalledProcessError:
                    if flags == FALLBACK_CFLAGS:
                        raise
                    # e.g. a compiler that does not know -march=native: retry with the plain flags
                    _run_compiler([_compiler(), *FALLBACK_CFLAGS, *cmd[1 + len(flags):]])
                os.replace(tmp_lib, lib)  # atomic: concurrent workers never load a half-written file
            except (OSError, subprocess.SubprocessError):
                _FAILED.add(key)
                failed_marker.touch()
                tmp_lib.unlink(missing_ok=True)
                return F
            finally:
                src.unlink(missing_ok=True)
        try:
            G = ca.external(name, str(lib))
        except RuntimeError:
            _FAILED.add(key)
            return F
        _MEMO[key] = G
        return G


#: CasADi's C99 bodies of casadi_fmin / casadi_fmax call libm's fmin / fmax, which gcc does not inline
#: without -ffinite-math-only; these expressions have the same IEEE semantics (a NaN argument yields
#: the other argument, as fmin/fmax do), are branch-free after compilation and inline.
_MINMAX = (
    (b"return fmin(x, y);", b"return (y < x || x != x) ? y : x;"),
    (b"return fmax(x, y);", b"return (y > x || x != x) ? y : x;"),
)


def _inline_minmax(code: bytes) -> bytes:
    """The generated C code with the libm calls of casadi_fmin / casadi_fmax replaced by
    :data:`_MINMAX` (tests compare both against CasADi's virtual machine, NaN arguments included)."""
    for old, new in _MINMAX:
        code = code.replace(old, new)
    return code


def _run_compiler(cmd: list[str]) -> None:
    """Run the compiler in its own process group; on a timeout kill the whole group (the driver
    and its cc1 child) so that no orphaned compiler keeps running."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=COMPILE_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, cmd, stderr=err)


class Buffered:
    """Zero-copy calls of a Function through ``Function.buffer()``: inputs and outputs are numpy
    arrays owned by this object (``args[i]``, ``res[i]``, flat, column-major for matrices; the inputs
    start at the Function's defaults, 0 for most, e.g. ±inf bounds for an nlpsol); fill the inputs in
    place and call :meth:`__call__` (about 1 µs of overhead instead of ~15 µs)."""

    def __init__(self, F: ca.Function):
        self.F = F
        self.args = [np.full(F.nnz_in(i), float(F.default_in(i))) for i in range(F.n_in())]
        self.res = [np.zeros(F.nnz_out(i)) for i in range(F.n_out())]
        self._buf, self._trig = F.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self):
        self._trig()
        return self.res

    def stats(self) -> dict:
        """The Function's statistics of the last buffered call (e.g. an nlpsol's return status)."""
        return self._buf.stats()
