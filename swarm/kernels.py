"""The compiled kernels, two ways: numba's JIT, or an ahead-of-time build that needs no numba.

Every numeric kernel of the project is written once, in Python, under ``@njit(cache=True)`` from
this module (``from swarm.kernels import njit``). How it runs is decided once per process, at the
first kernel module imported:

* ``jit`` (the default: the lockstep world, the tests, the tools): ``numba.njit(cache=True)``,
  exactly as before.
* ``aot`` (the agent process, ``swarm agent``): the kernels that Python calls (``EXPORTS``) come
  from a native extension module compiled ahead of time by ``numba.pycc`` from the same
  functions. Loading it imports neither numba nor llvmlite, which are most of a JIT process's
  memory (an agent: 189 MB RSS under the JIT, 56 MB with the build). A kernel that is not in the
  build (simworld's, say) is compiled by numba on its first call, with a warning in the log.

The build is a subprocess (``python -m swarm.kernels build``) that runs under the JIT, so the
agent never loads numba even on its first start. It writes
``<cache>/swarm_kernels_<key>.<ext>``, where the cache is ``$SWARM_KERNEL_CACHE`` or
``~/.cache/swarm-gpvd/kernels`` and the key hashes the kernels' source files (all of
``swarm/geometry`` and ``swarm/estimation``, ``agent.py``, ``control.py``, ``weights.py`` and this
file), numba's, llvmlite's, numpy's and Python's versions and the CPU: an edit to any callee
gives a new build, never a stale one. It needs a C compiler (gcc) and Python's headers, and takes
about a minute. A lock file makes concurrent builders wait for one build. The fleet launcher
builds it before starting the agents (``simworld.fleet.launcher.warm_caches``); an agent that finds none
starts the build itself, and its kernels wait for it on their first call (the warm-up step). If
the build cannot be made or loaded, the agent logs why and numba compiles its kernels (same
results, more memory).

``SWARM_KERNELS=jit`` or ``aot`` in the environment forces the mode (``aot`` in any process
loads the build if it exists, without building). ``python -m swarm.kernels status`` prints the
key and the path. Results are the same bit for bit in both modes (``tests/test_kernels_aot.py``);
docs/geometry.md ("Compiled kernels") has the build notes.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import platform
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("swarm.kernels")

#: The kernels that Python code calls, with their argument types: the ahead-of-time build
#: exports exactly these. Types: f8 float64, i8 int64, b1 bool; ``[:]`` and ``[:,:]`` C-contiguous
#: arrays of one and two dimensions. Every other kernel is compiled into them as a callee.
EXPORTS: dict[str, str] = {
    "swarm.agent._cell_and_command":
        "i8 f8 f8 f8 f8 f8 f8 i8[:] i8[:] f8[:,:] f8[:] f8[:] f8[:] f8[:] i8[:] i8[:] f8[:,:] "
        "f8[:,:] f8 i8 i8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 b1",
    "swarm.agent._table_command":
        "i8 f8 f8 i8[:] f8[:,:] f8[:] f8[:] f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8",
    "swarm.estimation.neuron._flow": "f8 f8 f8 f8 f8 f8",
    "swarm.estimation.neuron._flow_pair": "f8 f8 f8 f8 f8 f8 f8 f8 f8",
    "swarm.geometry.tracing.build_packed":
        "i8 f8[:,:] f8[:] f8[:] f8[:,:] f8[:,:] f8 i8 i8 f8 f8 i8[:]",
    "swarm.geometry.tracing.radii_on": "f8[:,:] i8 f8[:] f8 f8 b1 f8 f8[:] i8[:]",
    "swarm.geometry.tracing.polygon_points":
        "f8[:,:] i8 f8[:] f8 f8 b1 f8 f8[:] f8[:] i8[:] f8",
    "swarm.geometry.density._gauss_moments":
        "f8[:,:] i8 f8[:] f8 f8 b1 f8 f8[:] f8[:] i8[:] f8[:,:] f8[:] f8[:] f8 f8",
    "swarm.control._offset_point_core": "f8 f8 f8 f8",
    "swarm.control._coverage_core": "f8 f8 f8 f8 f8 f8",
    "swarm.control._from_point_velocity_core": "f8 f8 f8 f8",
    "swarm.control._point_velocity_core": "f8 f8 f8 f8",
    "swarm.control._saturate_core": "f8 f8 f8 f8",
    "swarm.control._bad_disks": "f8[:,:] f8[:]",
    "swarm.control._guard_core": "f8 f8 f8 f8 f8[:,:] f8[:] f8 f8",
    "swarm.control._command_core": "f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8[:,:] f8[:]",
}

#: Source files whose contents key the build (relative to the ``swarm`` package).
_SOURCES = ("geometry", "estimation", "agent.py", "control.py", "weights.py", "kernels.py")
_PACKAGE = Path(__file__).resolve().parent
_DTYPES = {"f8": np.dtype(np.float64), "i8": np.dtype(np.int64), "b1": np.dtype(np.bool_)}
_BUILD_TIMEOUT_S = 900.0
_KEEP_BUILDS = 4

_mode: str | None = None  # "jit" or "aot", fixed by the first kernel module imported
_aot = None  # the loaded extension module
_registry: list[_Kernel] = []
_pending_build: subprocess.Popen | None = None  # a build started by ``prepare_aot``
_numba_njit = None


# ----------------------------------------------------------------------------------------------
# Types and keys


def parse_signature(text: str) -> list[tuple[str, int]]:
    """``EXPORTS`` notation as (type code, number of dimensions) per argument (0: a scalar)."""
    out = []
    for tok in text.split():
        code, _, dims = tok.partition("[")
        if code not in _DTYPES:
            raise ValueError(f"unknown type {tok!r}")
        out.append((code, 0 if not dims else dims.count(":")))
    return out


def cache_dir() -> Path:
    """Where the builds live: ``$SWARM_KERNEL_CACHE``, else ``$XDG_CACHE_HOME`` or ``~/.cache``
    under ``swarm-gpvd/kernels``."""
    env = os.environ.get("SWARM_KERNEL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "swarm-gpvd" / "kernels"


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "none"


def _cpu() -> str:
    """The CPU model and its feature flags (the build is compiled for this CPU)."""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        return platform.processor()
    first = text.split("\n\n", 1)[0]
    keep = [line for line in first.splitlines()
            if line.split(":")[0].strip() in ("vendor_id", "model name", "flags", "Features",
                                              "CPU implementer", "CPU part")]
    return "\n".join(keep)


def source_files() -> list[Path]:
    """The files whose contents key the build, sorted."""
    files: list[Path] = []
    for name in _SOURCES:
        p = _PACKAGE / name
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    return sorted(files)


def build_key() -> str:
    """Hash of everything a build depends on (24 hex digits)."""
    h = hashlib.sha256()
    for f in source_files():
        h.update(os.path.relpath(f, _PACKAGE).encode() + b"\0" + f.read_bytes() + b"\0")
    for part in (_version("numba"), _version("llvmlite"), np.__version__, sys.version,
                 sysconfig.get_config_var("EXT_SUFFIX") or "", platform.machine(), _cpu(),
                 repr(sorted(EXPORTS.items()))):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:24]


def module_name(key: str | None = None) -> str:
    return f"swarm_kernels_{key or build_key()}"


def build_path(key: str | None = None) -> Path:
    """Path of the extension module of the current sources (it may not exist yet)."""
    name = module_name(key)
    return cache_dir() / (name + (sysconfig.get_config_var("EXT_SUFFIX") or ".so"))


# ----------------------------------------------------------------------------------------------
# The decorator and the two modes


class _Kernel:
    """A kernel in ``aot`` mode: the build's function (arrays made C-contiguous of the declared
    type first, as the JIT would have compiled for them); while the build is being made, a
    placeholder that waits for it on its first call; for a kernel the build lacks, numba."""

    __slots__ = ("__wrapped__", "_arrays", "_dispatcher", "_impl", "name", "py_func")

    def __init__(self, name: str, py_func, impl, arrays) -> None:
        self.name, self.py_func, self._impl, self._arrays = name, py_func, impl, arrays
        self._dispatcher = None
        self.__wrapped__ = py_func

    def __call__(self, *args):
        impl = self._impl
        if impl is None:
            _bind(self)
            impl = self._impl
        for i, dt, nd in self._arrays:
            a = args[i]
            if type(a) is not np.ndarray or a.dtype != dt or a.ndim != nd \
                    or not a.flags.c_contiguous:
                args = _conform(args, self._arrays)
                break
        return impl(*args)

    def __repr__(self) -> str:
        how = "unbound" if self._impl is None else "jit" if self._dispatcher is not None \
            else "aot"
        return f"<kernel {self.name} ({how})>"


def _conform(args, arrays) -> tuple:
    out = list(args)
    for i, dt, nd in arrays:
        a = np.ascontiguousarray(out[i], dtype=dt)
        if a.ndim != nd:
            raise TypeError(f"argument {i}: expected {nd} dimensions, got {a.ndim}")
        out[i] = a
    return tuple(out)


def njit(*args, **kwargs):
    """``numba.njit`` for this project's kernels (used as ``@njit(cache=True)``)."""
    if args and callable(args[0]):
        return _decorate(args[0], kwargs)
    return lambda f: _decorate(f, kwargs)


def _decorate(f, kwargs):
    name = f"{f.__module__}.{f.__name__}"
    if _decide_mode() == "jit":
        return _jit(**kwargs)(f)
    sig = EXPORTS.get(name)
    arrays = ()
    if sig is not None:
        arrays = tuple((i, _DTYPES[c], nd) for i, (c, nd) in enumerate(parse_signature(sig))
                       if nd)
    impl = getattr(_aot, _symbol(name), None) if sig is not None and _aot is not None else None
    k = _Kernel(name, f, impl, arrays)
    _registry.append(k)
    return k


def numba_cache_dir() -> Path:
    """Where numba's JIT keeps its compiled kernels: ``numba/`` in :func:`cache_dir`. Never next
    to the sources, which for a regular install is site-packages: files written there outlive an
    uninstall and turn ``site-packages/swarm`` into a namespace package that shadows a later
    editable install. ``NUMBA_CACHE_DIR`` in the environment still wins."""
    return cache_dir() / "numba"


def _jit(**kwargs):
    global _numba_njit
    if _numba_njit is None:
        import numba
        from numba import njit as numba_njit

        if not numba.config.CACHE_DIR:
            numba.config.CACHE_DIR = str(numba_cache_dir())
        _numba_njit = numba_njit
    return _numba_njit(**(kwargs or {"cache": True}))


def _symbol(name: str) -> str:
    return name.replace(".", "__")


def _decide_mode() -> str:
    global _mode
    if _mode is None:
        want = os.environ.get("SWARM_KERNELS", "jit")
        _mode = "aot" if want == "aot" and _load(build_path()) else "jit"
    return _mode


def mode() -> str | None:
    """How this process's kernels run: "jit" (numba), "aot" (the build is loaded), "pending"
    (the build is being made), "fallback" (the build was asked for but could not be had: numba
    compiles the kernels on their first call), or None before any kernel module was imported."""
    if _mode != "aot":
        return _mode
    if _aot is not None:
        return "aot"
    return "pending" if _pending_build is not None else "fallback"


def _load(path: Path) -> bool:
    global _aot
    if not path.exists():
        return False
    try:
        loader = importlib.machinery.ExtensionFileLoader(path.name.split(".")[0], str(path))
        spec = importlib.util.spec_from_file_location(loader.name, path, loader=loader)
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
        missing = [n for n in EXPORTS if not hasattr(mod, _symbol(n))]
        if missing:
            raise ImportError(f"the build lacks {missing}")
    except Exception as exc:  # a broken or foreign file: the JIT instead
        log.warning("cannot load the ahead-of-time kernels %s (%s)", path, exc)
        return False
    _aot = mod
    for k in _registry:
        if k._impl is None and k.name in EXPORTS:
            k._impl = getattr(mod, _symbol(k.name))
    return True


def _bind(kernel: _Kernel) -> None:
    """First call of a kernel without an implementation: wait for a build in progress, then
    compile what is still missing with numba."""
    global _pending_build
    if _pending_build is not None:
        proc, _pending_build = _pending_build, None
        path = finish_build(proc)
        if path is not None and _load(path):
            log.info("numeric kernels: ahead-of-time build %s", path)
        else:
            log.warning("numeric kernels: no ahead-of-time build; using the numba JIT")
    if kernel._impl is None:
        _jit_pending(kernel)


def _jit_pending(kernel: _Kernel) -> None:
    """Compile a kernel that is not in the build with numba, on its first call, together with
    the kernels it calls: their names in the callers' module globals are rebound to numba
    dispatchers (what numba resolves), and each ``_Kernel`` forwards to its dispatcher."""
    closure: list[_Kernel] = []
    stack = [kernel]
    while stack:
        k = stack.pop()
        if any(k is c for c in closure):
            continue
        closure.append(k)
        g = k.py_func.__globals__
        stack += [v for n in k.py_func.__code__.co_names
                  if isinstance(v := g.get(n), _Kernel) and v._dispatcher is None]
    (log.warning if _aot is not None else log.info)(
        "kernel %s is not in the ahead-of-time build: compiling it with the numba JIT "
        "(with %d callees)", kernel.name, len(closure) - 1)
    for k in closure:
        k._dispatcher = _jit(cache=True)(k.py_func)
    for k in closure:
        g = k.py_func.__globals__
        for n in k.py_func.__code__.co_names:
            v = g.get(n)
            if isinstance(v, _Kernel):
                g[n] = v._dispatcher
    for k in closure:
        if k._impl is None:
            k._impl, k._arrays = k._dispatcher, ()


# ----------------------------------------------------------------------------------------------
# Building


def prepare_aot(build: bool = True) -> bool:
    """Choose the ``aot`` mode for this process; call it before importing any kernel module.

    With the build of the current sources on disk, it is loaded. Without it, if ``build``, its
    build starts in a subprocess, and the kernels wait for it on their first call (a failed build
    leaves them to numba, logged). False when the process uses the JIT (``SWARM_KERNELS=jit``, a
    kernel module imported already, or no build and ``build`` false)."""
    global _mode, _pending_build
    if _mode is not None:
        return _mode == "aot"
    if os.environ.get("SWARM_KERNELS") == "jit":
        _mode = "jit"
        return False
    path = build_path()
    if _load(path):
        _mode = "aot"
        log.info("numeric kernels: ahead-of-time build %s", path)
        return True
    if not build or path.exists():  # nothing to build from, or a build that does not load
        log.warning("numeric kernels: no ahead-of-time build; using the numba JIT")
        _mode = "jit"
        return False
    _mode = "aot"
    _pending_build = start_build()
    atexit.register(_stop_pending_build)
    return True


def _stop_pending_build() -> None:
    proc = _pending_build
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def ensure_built(timeout_s: float = _BUILD_TIMEOUT_S) -> Path | None:
    """The path of the build of the current sources, made first if missing (a subprocess under
    the JIT; concurrent callers wait for one build). None, with a warning, if it cannot be made."""
    path = build_path()
    if path.exists():
        return path
    return finish_build(start_build(), timeout_s)


def start_build() -> subprocess.Popen:
    """Start ``python -m swarm.kernels build`` (see ``finish_build``); its output goes to
    ``build-<key>-<pid>.log`` in the cache, kept if the build fails."""
    log.info("building the ahead-of-time kernels into %s (first use of these sources: about "
             "a minute)", cache_dir())
    cache_dir().mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, SWARM_KERNELS="jit")
    with open(_build_log(), "w") as out:
        return subprocess.Popen([sys.executable, "-m", "swarm.kernels", "build"], env=env,
                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                cwd=str(_PACKAGE.parent))


def finish_build(proc: subprocess.Popen, timeout_s: float = _BUILD_TIMEOUT_S) -> Path | None:
    """Wait for a build started by ``start_build``; its path, or None (logged) if it failed."""
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        log.warning("the ahead-of-time kernel build took over %.0f s: stopped", timeout_s)
        return None
    path = build_path()
    if proc.returncode == 0 and path.exists():
        _build_log().unlink(missing_ok=True)
        return path
    try:
        tail = "\n".join(_build_log().read_text().strip().splitlines()[-12:])
    except OSError:
        tail = ""
    log.warning("the ahead-of-time kernel build failed (exit %s; log %s):\n%s",
                proc.returncode, _build_log(), tail)
    return None


def _build_log() -> Path:
    return cache_dir() / f"build-{build_key()}-{os.getpid()}.log"


def build(force: bool = False) -> Path:
    """Compile the build of the current sources (in this process, which must be in ``jit``
    mode), under a lock; returns its path."""
    import fcntl

    if _decide_mode() != "jit":
        raise RuntimeError("the ahead-of-time build runs under the JIT (SWARM_KERNELS=jit)")
    key = build_key()
    path = build_path(key)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f"{module_name(key)}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists() and not force:
            return path
        t0 = time.monotonic()
        _compile(key, path)
        log.info("built %s in %.0f s", path, time.monotonic() - t0)
    _prune(path)
    return path


def _compile(key: str, path: Path) -> None:
    import importlib
    import tempfile
    import warnings

    from numba import types
    from numba.pycc import CC

    codes = {"f8": types.float64, "i8": types.int64, "b1": types.boolean}
    name = module_name(key)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
            cc = CC(name, source_module=__name__)
        cc.output_dir = tmp
        cc.target_cpu = "host"
        for full, sig in EXPORTS.items():
            mod_name, _, fn = full.rpartition(".")
            kernel = getattr(importlib.import_module(mod_name), fn)
            argtypes = tuple(codes[c] if nd == 0 else types.Array(codes[c], nd, "C")
                             for c, nd in parse_signature(sig))
            cc.export(_symbol(full), argtypes)(kernel.py_func)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cc.compile()
        built = Path(tmp) / cc.output_file
        os.replace(built, path)


def _prune(keep: Path) -> None:
    """Remove all but the newest few builds in the cache."""
    ext = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    builds = sorted(keep.parent.glob("swarm_kernels_*" + ext), key=lambda p: p.stat().st_mtime,
                    reverse=True)
    for p in builds[_KEEP_BUILDS:]:
        if p != keep:
            for q in (p, p.parent / (p.name[:-len(ext)] + ".lock")):
                try:
                    q.unlink()
                except OSError:
                    pass


def main(argv: list[str] | None = None) -> int:
    """``python -m swarm.kernels build [--force] | status``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m swarm.kernels")
    parser.add_argument("command", choices=("build", "status"))
    parser.add_argument("--force", action="store_true", help="rebuild even if present")
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(asctime)s %(name)s %(levelname)s %(message)s")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # temporary files are removed
    if args.command == "status":
        path = build_path()
        print(f"key {build_key()}\npath {path}\nbuilt {path.exists()}")
        return 0
    try:
        print(build(force=args.force))
    except Exception as exc:
        log.error("ahead-of-time kernel build failed: %s: %s", type(exc).__name__, exc)
        return 1
    return 0


if __name__ == "__main__":  # run as ``python -m swarm.kernels``: use the package's module
    from swarm.kernels import main as _main  # noqa: PLW0406

    sys.exit(_main())
