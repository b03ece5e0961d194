"""Native compilation of CasADi Functions for the hot path, with a disk cache and a fallback.

:func:`compiled` takes a ``casadi.Function`` (SX), generates its C code, compiles it with the system
C compiler into a shared library under a cache directory keyed by the hash of the code, and loads it
back with ``casadi.external``. Identical graphs (the same camera, the same n) reuse the library
across processes and sessions, so Monte Carlo workers do not recompile. When no compiler is found,
compilation fails, or ``MNBV_COMPILE=0`` is set, the original (virtual-machine) Function is returned:
results are the same to rounding, only slower. Tests compare both paths.

Environment: ``MNBV_COMPILE`` (``0`` disables), ``MNBV_CACHE_DIR`` (default ``~/.cache/mnbv_opt``),
``CC`` (default ``gcc``, else ``cc``), ``MNBV_CFLAGS`` (default :data:`DEFAULT_CFLAGS`),
``MNBV_COMPILE_NOTICE`` (``1``: always say on stderr when C code is compiled, ``0``: never; unset:
only when stderr is a terminal, so pipes, ``--json`` output and test logs stay quiet).

**Cache security.** The cache holds shared libraries that are loaded into the process, so a
library planted there by someone else would run as the user. The cache directory is created
private (mode 0700), and libraries are loaded only from a directory owned by the user and not
writable by group or others (:func:`unsafe_reason`), and only files owned by the user and not
writable by others. Otherwise the Functions are compiled into a private temporary directory of the
process (removed at exit), and stderr says so once.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import signal
import stat
import subprocess
import sys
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


def requested_cache_dir() -> Path:
    """The cache directory asked for: ``MNBV_CACHE_DIR`` or ``~/.cache/mnbv_opt``."""
    env = os.environ.get("MNBV_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "mnbv_opt"


def unsafe_reason(path: Path, directory: bool = True) -> str | None:
    """None when libraries may be loaded from ``path`` (a directory, or with ``directory=False`` a
    library file): it is owned by this user and not writable by group or others. Else the reason."""
    try:
        st = os.stat(path)
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    if directory and not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if not directory and not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"is owned by another user (uid {st.st_uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        who = " and ".join(w for w, bit in (("group", stat.S_IWGRP), ("others", stat.S_IWOTH)) if st.st_mode & bit)
        return f"is writable by {who} (mode {stat.S_IMODE(st.st_mode):o})"
    return None


#: the private temporary directory of this process per unsafe cache directory asked for
_PRIVATE: dict[str, Path] = {}


def _private_dir(requested: Path, why: str) -> Path:
    """A private temporary directory (0700, removed at exit) standing in for an unsafe cache
    directory; stderr says so once per process and directory."""
    key = str(requested)
    d = _PRIVATE.get(key)
    if d is None:
        d = _PRIVATE[key] = Path(tempfile.mkdtemp(prefix="mnbv_opt_cache_"))
        atexit.register(shutil.rmtree, d, True)
        print(f"mnbv: the compile cache {requested} {why}: its libraries are not loaded (make it private with "
              f"'chmod go-w', or set MNBV_CACHE_DIR); compiling into the private temporary directory {d} for "
              "this process instead", file=sys.stderr)
    return d


def cache_dir() -> Path:
    """The directory compiled libraries are written to and loaded from: :func:`requested_cache_dir`,
    created private (0700) if missing, when it is safe (:func:`unsafe_reason`); otherwise a private
    temporary directory of this process (said once on stderr)."""
    d = requested_cache_dir()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        why = unsafe_reason(d)
    except OSError as e:
        why = f"cannot be created ({e.strerror})"
    return d if why is None else _private_dir(d, why)


_NOTICE: list = []


def _compile_notice(name: str, directory: Path) -> None:
    """One line on stderr, once per process, when C code is compiled (not when a library is
    loaded from the cache): with ``MNBV_COMPILE_NOTICE=1``, or unset and stderr a terminal."""
    if _NOTICE:
        return
    env = os.environ.get("MNBV_COMPILE_NOTICE")
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):
        tty = False
    if env == "1" or (env is None and tty):
        _NOTICE.append(name)
        print(f"mnbv: compiling the model's C code once (first use of this camera and target count: {name}), "
              f"cached in {directory}", file=sys.stderr)


def source_and_key(F: ca.Function, flags: tuple | None = None) -> tuple[bytes, str]:
    """The C code :func:`compiled` builds for ``F`` and its cache key (the library is
    ``<name>_<key>.so`` in :func:`cache_dir`): the hash of the code, the compiler, the flags and,
    with ``-march=native``, the CPU."""
    name = F.name()
    with tempfile.TemporaryDirectory() as tmp:
        cfile = Path(tmp) / f"{name}.c"
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(F)
        cg.generate(tmp + os.sep)
        code = _inline_minmax(cfile.read_bytes())
    flags = compile_flags() if flags is None else tuple(flags)
    native = any(f.startswith(("-march=native", "-mcpu=native", "-mtune=native")) for f in flags)
    salt = _compiler().encode() + " ".join(flags).encode() + (_cpu_signature() if native else b"")
    return code, hashlib.sha256(code + salt).hexdigest()[:20]


def compiled(F: ca.Function, flags: tuple | None = None, max_bytes: int | None = None) -> ca.Function:
    """Return a natively compiled equivalent of ``F`` (same name, inputs, outputs), or ``F`` itself;
    ``flags``: the C flags (default :func:`compile_flags`; long straight-line kernels compile much
    faster with :data:`NLP_CFLAGS`); ``max_bytes``: the largest C code compiled (default
    :data:`MAX_CODE_BYTES`)."""
    if not compile_enabled():
        return F
    name = F.name()
    code, key = source_and_key(F, flags)
    with _LOCK:
        if key in _MEMO:
            return _MEMO[key]
        lib = _library(name, code, key, flags, max_bytes)
        if lib is None:
            return F
        try:
            G = ca.external(name, str(lib))
        except RuntimeError:
            _FAILED.add(key)
            return F
        _MEMO[key] = G
        return G


def _library(name: str, code: bytes, key: str, flags: tuple | None = None, max_bytes: int | None = None) -> Path | None:
    """The cached shared library ``<name>_<key>.so`` of C ``code``, compiled on first use with
    ``flags`` (default :func:`compile_flags`); None when it cannot be had (too large, the compiler
    failed now or in an earlier process). Call with ``_LOCK``."""
    if key in _FAILED:
        return None
    flags = compile_flags() if flags is None else tuple(flags)
    directory = cache_dir()
    lib = directory / f"{name}_{key}.so"
    if lib.exists() and unsafe_reason(lib, directory=False) is not None:
        # a library this user did not write (or others may change): never load it
        directory = _private_dir(lib, unsafe_reason(lib, directory=False))
        lib = directory / lib.name
    failed_marker = lib.with_suffix(".failed")
    if failed_marker.exists():  # an earlier process could not compile this code: do not retry
        _FAILED.add(key)
        return None
    if not lib.exists():
        if len(code) > (MAX_CODE_BYTES if max_bytes is None else max_bytes):  # gcc's time and memory grow fast
            _FAILED.add(key)
            return None
        _compile_notice(name, directory)
        src = directory / f"{name}_{key}.{os.getpid()}.c"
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
            os.chmod(tmp_lib, 0o700)  # the user's alone, whatever the umask (loaded only if so)
            os.replace(tmp_lib, lib)  # atomic: concurrent workers never load a half-written file
        except (OSError, subprocess.SubprocessError):
            _FAILED.add(key)
            failed_marker.touch()
            tmp_lib.unlink(missing_ok=True)
            return None
        finally:
            src.unlink(missing_ok=True)
    return lib


#: the C flags of a solver's compiled oracle (:func:`compiled_nlpsol`): its Hessians are long
#: straight-line code, which ``-O1`` compiles several times faster than ``-O3`` for a few per cent
#: of run time; ``-O0`` (``fast=False``) compiles about five times faster again and runs about half
#: as fast, for a solver that only runs when another fails
NLP_CFLAGS = ("-O1", "-ffp-contract=off")
NLP_CFLAGS_QUICK = ("-O0", "-ffp-contract=off")


#: the oracle Functions a solver may call (sqpmethod: nlp_fg, nlp_jac_fg, nlp_hess_l, ...; Ipopt:
#: nlp_f, nlp_g, nlp_grad_f, nlp_jac_g, nlp_hess_l); a compiled solver finds them by these names
ORACLE_NAMES = ("nlp_f", "nlp_g", "nlp_fg", "nlp_grad", "nlp_grad_f", "nlp_jac_g", "nlp_jac_fg", "nlp_hess_l")


def _oracle_code(S: ca.Function, name: str) -> bytes:
    """The C code of the oracle Functions solver S uses (what ``generate_dependencies`` writes, here
    into a temporary directory rather than the working directory)."""
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    cg.add(S.oracle())  # "nlp" itself: (x, p) -> (f, g)
    for f in ORACLE_NAMES:
        if S.has_function(f):
            cg.add(S.get_function(f))
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + os.sep)
        return _inline_minmax((Path(tmp) / f"{name}.c").read_bytes())


def compiled_nlpsol(name: str, plugin: str, nlp: dict, opts: dict, fast: bool = True) -> ca.Function:
    """``casadi.nlpsol(name, plugin, nlp, opts)`` whose oracle (objective, constraints and their
    derivatives, the Functions the solver calls) is natively compiled and cached like
    :func:`compiled`: the solver's ``generate_dependencies`` C code, hashed, compiled once into the
    cache and loaded by every later process. Without a compiler (or with ``MNBV_COMPILE=0``), or when
    compilation fails, the solver on the virtual machine (same results to rounding, slower).
    ``fast``: compiled with :data:`NLP_CFLAGS` (else :data:`NLP_CFLAGS_QUICK`, for a fallback)."""
    S = ca.nlpsol(name, plugin, nlp, opts)
    flags = NLP_CFLAGS if fast else NLP_CFLAGS_QUICK
    if not compile_enabled():
        return S
    code = _oracle_code(S, name)
    salt = (_compiler() or "").encode() + " ".join(flags).encode() + plugin.encode()
    key = hashlib.sha256(code + salt).hexdigest()[:20]
    with _LOCK:
        lib = _library(f"{name}_oracle", code, key, flags)
        if lib is None:
            return S
        try:
            return ca.nlpsol(name, plugin, str(lib), opts)
        except RuntimeError:
            _FAILED.add(key)
            return S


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
    place and call :meth:`__call__` (about 1 µs of overhead instead of ~15 µs). :attr:`trigger` runs
    the Function without building the result list (the hot path's call); :meth:`bind_arg` points an
    input at another array (one that another Buffered's output lives in, for chained calls)."""

    def __init__(self, F: ca.Function):
        self.F = F
        self.args = [np.full(F.nnz_in(i), float(F.default_in(i))) for i in range(F.n_in())]
        self.res = [np.zeros(F.nnz_out(i)) for i in range(F.n_out())]
        self._buf, self._trig = F.buffer()
        self.trigger = self._trig
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def bind_arg(self, i: int, array: np.ndarray) -> None:
        """Input ``i`` reads ``array`` (contiguous float64 of the input's size; the caller keeps it alive)."""
        self._buf.set_arg(i, memoryview(array))

    def __call__(self):
        self._trig()
        return self.res

    def stats(self) -> dict:
        """The Function's statistics of the last buffered call (e.g. an nlpsol's return status)."""
        return self._buf.stats()


class BufferedSolver(Buffered):
    """An nlpsol Function called through ``Function.buffer()`` (about 0.3 ms less per call than the
    dict call), its inputs and outputs also by name: ``ins[name]`` / ``outs[name]`` (the inputs
    start at the solver's defaults, e.g. ±inf variable bounds); ``stats()`` those of the last call.
    Not re-entrant (callers hold their cache's lock or one thread per process)."""

    def __init__(self, S: ca.Function):
        super().__init__(S)
        self.ins = dict(zip(S.name_in(), self.args, strict=True))
        self.outs = dict(zip(S.name_out(), self.res, strict=True))
