"""The compiled kernels, two ways: numba's JIT, or an ahead-of-time build that needs no numba.

Every numeric kernel of the project is written once, in Python, under ``@njit(cache=True)`` from
this module (``from swarm.kernels import njit``). How it runs is decided once per process, at the
first kernel module imported:

* ``jit`` (the default: the lockstep world, the tests, the tools): ``numba.njit(cache=True)``,
  exactly as before.
* ``aot`` (the agent process, ``swarm agent``): the kernels that Python calls come from a native
  extension module compiled ahead of time by ``numba.pycc`` from the same functions. Loading it
  imports neither numba nor llvmlite, which are most of a JIT process's memory (an agent: 189 MB
  RSS under the JIT, 56 MB with the build). A kernel that is not in the build (simworld's, say)
  is compiled by numba on its first call, with a warning in the log.

What the build exports is declared where each kernel is defined: ``@njit(cache=True,
export=True)`` marks a kernel that Python code calls, and its argument types for the build are
read from its annotations, the same ones mypy checks: ``float`` (float64), ``int`` (int64),
``bool``, the C-contiguous array aliases of ``swarm.arrays`` (``FloatVector``, ``FloatMatrix``,
``IntVector``) and tuples of these (grouped arguments). ``exports()`` collects them; every other
kernel is compiled into the exported ones as a callee. An exported kernel returns plain tuples,
never a named tuple: boxing one would import numba into the agent.

The build is a subprocess (``python -m swarm.kernels build``) that runs under the JIT, so the
agent never loads numba even on its first start. It writes
``<cache>/swarm_kernels_<key>.<ext>``, where the cache is ``$SWARM_KERNEL_CACHE`` or
``~/.cache/swarm-gpvd/kernels`` and the key hashes the kernels' source files (all of
``swarm/geometry`` and ``swarm/estimation``, ``agent.py``, ``control.py``, ``safety.py``, ``weights.py`` and this
file, so the declared exports too), numba's, llvmlite's, numpy's and Python's versions and the
CPU: an edit to any callee gives a new build, never a stale one. It needs a C compiler (gcc) and
Python's headers, and takes about a minute. A lock file makes concurrent builders wait for one
build. The fleet launcher builds it before starting the agents
(``simworld.fleet.launcher.warm_caches``); an agent that finds none starts the build itself, and
its kernels wait for it on their first call (the warm-up step). If the build cannot be made or
loaded, the agent logs why and numba compiles its kernels (same results, more memory).

``SWARM_KERNELS=jit`` or ``aot`` in the environment forces the mode (``aot`` in any process
loads the build if it exists, without building). ``python -m swarm.kernels status`` prints the
key and the path. Results are the same bit for bit in both modes (``tests/test_kernels_aot.py``);
docs/geometry.md ("Compiled kernels") has the build notes.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib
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
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ParamSpec, TypeAlias, TypeVar, overload

import numpy as np

from swarm.arrays import ArrayType
from swarm.kernel_cache import cache_dir, numba_cache_dir

log = logging.getLogger("swarm.kernels")

# ----------------------------------------------------------------------------------------------
# Declared argument types


#: An argument type for the build: a scalar code ("f8", "i8", "b1"), an array, or a tuple of these.
ArgType: TypeAlias = "str | ArrayType | tuple[ArgType, ...]"

_SCALARS: dict[object, str] = {float: "f8", int: "i8", bool: "b1"}
_DTYPES = {"f8": np.dtype(np.float64), "i8": np.dtype(np.int64), "b1": np.dtype(np.bool_)}


@dataclass(frozen=True)
class Export:
    """A kernel the build exports: ``name`` (module.function), its Python function and the
    argument types read from its annotations."""

    name: str
    py_func: Callable[..., Any]
    args: tuple[ArgType, ...]


def argument_types(func: Callable[..., Any]) -> tuple[ArgType, ...]:
    """The build's argument types of kernel ``func``, from its annotations; TypeError for an
    argument without one or with one the build cannot express."""
    code = func.__code__
    names = code.co_varnames[:code.co_argcount]
    where = f"{func.__module__}.{func.__qualname__}"
    if code.co_kwonlyargcount or code.co_flags & 0x0C or func.__defaults__:  # *args, **kwargs
        raise TypeError(f"{where}: an exported kernel takes positional arguments only, "
                        "without defaults")
    hints = typing.get_type_hints(func, include_extras=True)
    out = []
    for n in names:
        if n not in hints:
            raise TypeError(f"{where}: argument {n!r} of an exported kernel has no annotation")
        out.append(_arg_type(hints[n], f"{where}: argument {n!r}"))
    return tuple(out)


def _arg_type(hint: object, where: str) -> ArgType:
    if hint in _SCALARS:
        return _SCALARS[hint]
    origin = typing.get_origin(hint)
    if origin is Annotated:
        for meta in getattr(hint, "__metadata__", ()):
            if isinstance(meta, ArrayType):
                return meta
    elif origin is tuple:
        items = typing.get_args(hint)
        if items and Ellipsis not in items:
            return tuple(_arg_type(t, where) for t in items)
    raise TypeError(f"{where}: annotated {hint!r}; an exported kernel's arguments are float, "
                    "int, bool, FloatVector, FloatMatrix, IntVector or tuples of these")


def _array_paths(args: tuple[ArgType, ...]) -> tuple[tuple[tuple[int, ...], np.dtype[Any], int],
                                                     ...]:
    """(where, dtype, ndim) of every array among the arguments; ``where`` indexes the argument,
    then the items of the tuples holding it."""
    out: list[tuple[tuple[int, ...], np.dtype[Any], int]] = []

    def walk(t: ArgType, path: tuple[int, ...]) -> None:
        if isinstance(t, ArrayType):
            out.append((path, _DTYPES[t.code], t.ndim))
        elif isinstance(t, tuple):
            for j, item in enumerate(t):
                walk(item, path + (j,))

    for i, t in enumerate(args):
        walk(t, (i,))
    return tuple(out)


def numba_type(t: ArgType) -> Any:
    """The numba type of an argument type (imports numba)."""
    types: Any = importlib.import_module("numba").types  # numba is untyped

    if isinstance(t, ArrayType):
        return types.Array(numba_type(t.code), t.ndim, "C")
    if isinstance(t, tuple):
        return types.BaseTuple.from_types([numba_type(item) for item in t])
    return {"f8": types.float64, "i8": types.int64, "b1": types.boolean}[t]


#: Source files whose contents key the build (relative to the ``swarm`` package); exported
#: kernels must live in them.
_SOURCES = ("geometry", "estimation", "agent.py", "control.py", "safety.py", "weights.py",
            "kernels.py", "arrays.py")
_PACKAGE = Path(__file__).resolve().parent
_BUILD_TIMEOUT_S = 900.0
_KEEP_BUILDS = 4

_mode: str | None = None  # "jit" or "aot", fixed by the first kernel module imported
_aot: Any = None  # the loaded extension module
_registry: list[_Kernel] = []
_exports: dict[str, Export] = {}  # filled as the kernel modules are imported
_pending_build: subprocess.Popen[bytes] | None = None  # a build started by ``prepare_aot``
_numba_njit: Any = None


def source_modules() -> list[str]:
    """The modules of the build's source files (whose exported kernels the build holds)."""
    out = []
    for f in source_files():
        parts = f.relative_to(_PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return [m for m in out if m != __name__ and m != "swarm.kernels"]


def _in_sources(module: str) -> bool:
    rel = module.split(".")[1:] if module.startswith("swarm.") else []
    return bool(rel) and (rel[0] in _SOURCES or f"{rel[0]}.py" in _SOURCES)


def exports() -> dict[str, Export]:
    """Every kernel the build exports, by name; the source modules are imported first."""
    for m in source_modules():
        importlib.import_module(m)
    return dict(sorted(_exports.items()))


# ----------------------------------------------------------------------------------------------
# Keys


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
                 sysconfig.get_config_var("EXT_SUFFIX") or "", platform.machine(), _cpu()):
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

P = ParamSpec("P")
R = TypeVar("R")


class _Kernel:
    """A kernel in ``aot`` mode: the build's function (arrays made C-contiguous of the declared
    type first, as the JIT would have compiled for them); while the build is being made, a
    placeholder that waits for it on its first call; for a kernel the build lacks, numba."""

    __slots__ = ("__wrapped__", "_args", "_arrays", "_dispatcher", "_impl", "name", "py_func")

    def __init__(self, name: str, py_func: Callable[..., Any], impl: Any,
                 args: tuple[ArgType, ...] | None) -> None:
        self.name, self.py_func, self._impl, self._args = name, py_func, impl, args
        self._arrays = _array_paths(args) if args is not None else ()
        self._dispatcher: Any = None
        self.__wrapped__ = py_func

    def __call__(self, *args: Any) -> Any:
        impl = self._impl
        if impl is None:
            _bind(self)
            impl = self._impl
        for path, dt, nd in self._arrays:
            a = args[path[0]]
            for j in path[1:]:
                a = a[j]
            if type(a) is not np.ndarray or a.dtype != dt or a.ndim != nd \
                    or not a.flags.c_contiguous:
                args = _conform(args, self._args or ())
                break
        return impl(*args)

    @property
    def exported(self) -> bool:
        return self._args is not None

    def __repr__(self) -> str:
        how = "unbound" if self._impl is None else "jit" if self._dispatcher is not None \
            else "aot"
        return f"<kernel {self.name} ({how})>"


def _conform(args: tuple[Any, ...], types: tuple[ArgType, ...]) -> tuple[Any, ...]:
    return tuple(_conform_value(a, t, str(i)) for i, (a, t) in enumerate(zip(args, types)))


def _conform_value(value: Any, t: ArgType, where: str) -> Any:
    if isinstance(t, ArrayType):
        a = np.ascontiguousarray(value, dtype=_DTYPES[t.code])
        if a.ndim != t.ndim:
            raise TypeError(f"argument {where}: expected {t.ndim} dimensions, got {a.ndim}")
        return a
    if isinstance(t, tuple):
        return tuple(_conform_value(v, item, f"{where}[{j}]")
                     for j, (v, item) in enumerate(zip(value, t)))
    return value


@overload
def njit(func: Callable[P, R], /) -> Callable[P, R]: ...


@overload
def njit(*, cache: bool = True, export: bool = False) -> Callable[[Callable[P, R]],
                                                                  Callable[P, R]]: ...


def njit(func: Callable[P, R] | None = None, /, *, cache: bool = True,
         export: bool = False) -> Any:
    """``numba.njit`` for this project's kernels (used as ``@njit(cache=True)``); ``export``:
    Python code calls this kernel, so the ahead-of-time build exports it, with the argument types
    of its annotations. The decorated kernel keeps the function's type."""
    if func is not None:
        return _decorate(func, cache, export)

    def decorate(f: Callable[P, R]) -> Callable[P, R]:
        return _decorate(f, cache, export)

    return decorate


def _decorate(f: Callable[P, R], cache: bool, export: bool) -> Callable[P, R]:
    name = f"{f.__module__}.{f.__qualname__}"
    args = None
    if export:
        if not _in_sources(f.__module__):
            raise ValueError(f"{name}: an exported kernel must live in the build's sources "
                             f"(swarm/ {', '.join(_SOURCES)})")
        args = argument_types(f)
        _exports[name] = Export(name, f, args)
    if _decide_mode() == "jit":
        return typing.cast(Callable[P, R], _jit(cache=cache)(f))
    impl = None
    if args is not None and _aot is not None:
        impl = getattr(_aot, _symbol(name), None)
        if impl is None:
            log.warning("the ahead-of-time kernels lack %s", name)
    k = _Kernel(name, f, impl, args)
    _registry.append(k)
    return typing.cast(Callable[P, R], k)


def _jit(cache: bool = True) -> Any:
    global _numba_njit
    if _numba_njit is None:
        import numba
        from numba import njit as numba_njit

        from swarm import compile_progress

        config: Any = numba.config  # its settings are made at run time
        if not config.CACHE_DIR:
            config.CACHE_DIR = str(numba_cache_dir())
        compile_progress.install()  # counts compile seconds, feeds the commands' progress line
        _numba_njit = numba_njit
    return _numba_njit(cache=cache)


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
        if spec is None:
            raise ImportError("not a module")
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
        missing = [k.name for k in _registry if k.exported and not hasattr(mod, _symbol(k.name))]
        if missing:
            raise ImportError(f"the build lacks {missing}")
    except Exception as exc:  # a broken or foreign file: the JIT instead
        log.warning("cannot load the ahead-of-time kernels %s (%s)", path, exc)
        return False
    _aot = mod
    for k in _registry:
        if k._impl is None and k.exported:
            k._impl = getattr(mod, _symbol(k.name), None)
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


def start_build() -> subprocess.Popen[bytes]:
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


def finish_build(proc: subprocess.Popen[bytes], timeout_s: float = _BUILD_TIMEOUT_S) -> Path | None:
    """Wait for a build started by ``start_build``; its path, or None (logged) if it failed."""
    from swarm.compile_progress import activity

    try:
        with activity("building the ahead-of-time kernels with the C compiler (about a minute)"):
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
    import tempfile
    import warnings

    CC: Any = importlib.import_module("numba.pycc").CC  # numba is untyped

    name = module_name(key)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
            cc = CC(name, source_module=__name__)
        cc.output_dir = tmp
        cc.target_cpu = "host"
        for export in exports().values():
            argtypes = tuple(numba_type(t) for t in export.args)
            cc.export(_symbol(export.name), argtypes)(export.py_func)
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
    from swarm.compile_progress import activity, start_progress

    line = start_progress("swarm.kernels")
    try:
        with activity(f"building the ahead-of-time kernels into {cache_dir()}"):
            path = build(force=args.force)
        line.stop()
        print(path)
    except Exception as exc:
        log.error("ahead-of-time kernel build failed: %s: %s", type(exc).__name__, exc)
        return 1
    return 0


if __name__ == "__main__":  # run as ``python -m swarm.kernels``: use the package's module
    from swarm.kernels import main as _main  # noqa: PLW0406

    sys.exit(_main())
