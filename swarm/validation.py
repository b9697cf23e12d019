"""Typed readers for the project's TOML files, and the one error hierarchy their loaders raise.

Every loader (the agent config, the scenario with its ``[network]`` and ``[[faults]]``, the
experiment suite, the fleet inventory, the bridge settings) reads its values through these
readers, so that a type, a bound or an unknown key is checked and reported the same way in
every file. The readers are pure; :func:`read_toml` is the only function here that reads a file.
This module imports no numeric kernel, no numba and nothing of simworld (the bridge and deploy
import it); numpy is imported only by the grid readers, when they are called.

Key paths name a value the way its file does: tables joined by ``.``, array positions in
brackets counting from 0, the top level as ``""``: ``robots[3].radius: must be >= 0, got -0.1``.

Numbers: a number is an int or a float, never a bool. NaN is never accepted. Infinity is
rejected too, except by a reader called with ``allow_inf=True`` (the bounds still apply to it).
Integers and the elements of vectors, 1-D arrays and grids are always finite.

Errors: :class:`ConfigError` (a ``ValueError``, so ``except ValueError`` still catches it) holds
the key path (``key``), the reason and the file; its text is ``"<file>: <key>: <reason>"``
without the parts that are not known. Each kind of file has its subclass: :class:`ScenarioError`
(the scenario, its ``[network]`` and ``[[faults]]`` included), :class:`AgentConfigError`,
:class:`SuiteError`, :class:`InventoryError`, :class:`BridgeConfigError`, :class:`MapError`.
Readers raise the base
class; a loader turns what is raised inside it into its own kind with :func:`errors_as`, which
also names the file.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from os import PathLike
from typing import TYPE_CHECKING, Any, NoReturn, TypeVar

if TYPE_CHECKING:
    import numpy as np

T = TypeVar("T")
E = TypeVar("E", bound="ConfigError")


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


class ConfigError(ValueError):
    """A value of a config or scenario file that cannot be used: ``reason``, at key path ``key``
    (``""``: the file as a whole), in ``file`` (None: not read from a file)."""

    def __init__(self, reason: str, key: str = "", file: str | PathLike[str] | None = None) -> None:
        self.reason = reason
        self.key = key
        self.file = None if file is None else str(file)
        super().__init__(": ".join(part for part in (self.file, key, reason) if part))

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.reason, self.key, self.file)


class ScenarioError(ConfigError):
    """A broken scenario file (``swarm.mission.scenario``), its ``[network]`` and ``[[faults]]``
    (``swarm.mission.faults``) included."""


class AgentConfigError(ConfigError):
    """A broken agent config (``swarm agent --config``, ``swarm.config``)."""


class SuiteError(ConfigError):
    """A broken experiment suite (``simworld.experiments.suite``)."""


class InventoryError(ConfigError):
    """A broken fleet inventory (``deploy.inventory``)."""


class BridgeConfigError(ConfigError):
    """Broken bridge settings (``swarm-bridge --config``, ``bridge.config``)."""


class MapError(ConfigError):
    """A broken ROS map_server map (its YAML file or image, ``swarm.mission.occupancy``)."""


def fail(key: str, reason: str) -> NoReturn:
    """Raise a ConfigError for the value at ``key``."""
    raise ConfigError(reason, key)


_KEYED = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*|\[\d+\])*): (.+)$", re.DOTALL)


def as_config_error(exc: ValueError, parent: str = "") -> ConfigError:
    """A ConfigError for the ValueError of a constructor or checker outside this module
    (``ZenohSettings``, ``check_fleet``, ...): a message of the form ``key: reason`` gives the key,
    below ``parent``; any other message is the reason, at ``parent``."""
    if isinstance(exc, ConfigError):
        return exc
    m = _KEYED.match(str(exc))
    if m is None:
        return ConfigError(str(exc), parent)
    return ConfigError(m.group(2), join(parent, m.group(1)))


@contextmanager
def errors_as(kind: type[ConfigError], file: str | PathLike[str] | None = None) -> Iterator[None]:
    """Re-raise a ConfigError met inside as ``kind`` (same key and reason), naming ``file`` when
    given. A context manager and a decorator (``@errors_as(ScenarioError)``)."""
    try:
        yield
    except ConfigError as exc:
        if type(exc) is kind and (file is None or exc.file is not None):
            raise
        raise kind(exc.reason, exc.key, exc.file if file is None else file) from None


def read_toml(path: str | PathLike[str], kind: type[ConfigError], what: str = "config") -> dict[str, Any]:
    """The mapping of the TOML file at ``path``; ``kind`` naming the file when it is missing
    (``no such <what> file``), unreadable or not TOML."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise kind(f"no such {what} file", "", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise kind(f"cannot read: {exc}", "", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise kind(f"invalid TOML: {exc}", "", path) from None


# ---------------------------------------------------------------------------------------------
# Key paths, tables and keys
# ---------------------------------------------------------------------------------------------


def join(parent: str, key: str) -> str:
    """The key path of ``key`` in the table at ``parent``."""
    return f"{parent}.{key}" if parent else str(key)


def item(parent: str, index: int) -> str:
    """The key path of position ``index`` (from 0) of the array at ``parent``."""
    return f"{parent}[{index}]"


def table(value: Any, key: str, *, form: str = "a table") -> Mapping[str, Any]:
    """``value`` if it is a table (a mapping)."""
    if not isinstance(value, Mapping):
        fail(key, f"must be {form}, got {type(value).__name__}")
    return value


def check_keys(tbl: Mapping[str, Any], key: str, required: Iterable[str] = (), optional: Iterable[str] = (),
               *, context: str = "") -> None:
    """Reject a key of the table at ``key`` that is neither required nor optional, then a missing
    required key. ``context`` qualifies the unknown-key message (``"for kind 'kill'"``)."""
    required = tuple(required)
    allowed = set(required) | set(optional)
    unknown = f"unknown key {context} " if context else "unknown key "
    for k in tbl:
        if k not in allowed:
            fail(join(key, str(k)), f"{unknown}(allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in tbl:
            fail(join(key, k), "missing required key")


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""The default of :func:`get` for a key that must be there."""


def get(tbl: Mapping[str, Any], key: str, read: Callable[..., T], default: Any = REQUIRED, *,
        parent: str = "", **options: Any) -> T:
    """``read(tbl[key], <key path>, **options)``; ``default`` (returned as it is) when the key is
    absent, or a missing-key error when there is no default."""
    if key not in tbl:
        if default is REQUIRED:
            fail(join(parent, key), "missing required key")
        return default
    return read(tbl[key], join(parent, key), **options)


# ---------------------------------------------------------------------------------------------
# Scalars
# ---------------------------------------------------------------------------------------------


def is_number(value: Any) -> bool:
    """True for an int or a float (a bool is not a number)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _bound(b: float) -> str:
    return str(b) if isinstance(b, int) else f"{b:g}"


def _check_bounds(x: float, value: Any, key: str, gt: float | None, ge: float | None,
                  lt: float | None, le: float | None) -> None:
    ok = ((gt is None or x > gt) and (ge is None or x >= ge)
          and (lt is None or x < lt) and (le is None or x <= le))
    if ok:
        return
    lower = f"({_bound(gt)}" if gt is not None else (f"[{_bound(ge)}" if ge is not None else None)
    upper = f"{_bound(lt)})" if lt is not None else (f"{_bound(le)}]" if le is not None else None)
    if lower is not None and upper is not None:
        fail(key, f"must be in {lower}, {upper}, got {value!r}")
    for op, b in ((">", gt), (">=", ge), ("<", lt), ("<=", le)):
        if b is not None:
            fail(key, f"must be {op} {_bound(b)}, got {value!r}")


def number(value: Any, key: str, *, gt: float | None = None, ge: float | None = None,
           lt: float | None = None, le: float | None = None, allow_inf: bool = False) -> float:
    """``value`` as a float: a finite number (infinite too with ``allow_inf``; NaN never)
    within the bounds given (gt: >, ge: >=, lt: <, le: <=)."""
    if not is_number(value):
        fail(key, f"must be a number, got {value!r}")
    x = float(value)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        fail(key, f"must be a finite number, got {value!r}")
    _check_bounds(x, value, key, gt, ge, lt, le)
    return x


def integer(value: Any, key: str, *, gt: int | None = None, ge: int | None = None,
            lt: int | None = None, le: int | None = None) -> int:
    """``value`` if it is an integer (not a bool, not a float) within the bounds given."""
    if isinstance(value, bool) or not isinstance(value, int):
        fail(key, f"must be an integer, got {value!r}")
    _check_bounds(value, value, key, gt, ge, lt, le)
    return int(value)


def boolean(value: Any, key: str) -> bool:
    """``value`` if it is true or false."""
    if not isinstance(value, bool):
        fail(key, f"must be true or false, got {value!r}")
    return value


def string(value: Any, key: str, *, nonempty: bool = True, nonblank: bool = False) -> str:
    """``value`` if it is a string; not ``""`` with ``nonempty``, not only white space with
    ``nonblank``."""
    if not isinstance(value, str):
        fail(key, f"must be a string, got {value!r}")
    if (nonempty and not value) or (nonblank and not value.strip()):
        fail(key, "must not be empty")
    return value


def choice(value: Any, key: str, choices: Iterable[str]) -> str:
    """``value`` if it is one of the strings ``choices``."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------------
# Arrays
# ---------------------------------------------------------------------------------------------


def array(value: Any, key: str, *, form: str = "an array") -> list[Any]:
    """``value`` as a list if it is an array (a list or a tuple)."""
    if not isinstance(value, (list, tuple)):
        fail(key, f"must be {form}, got {value!r}")
    return list(value)


def strings(value: Any, key: str, *, nonempty: bool = False) -> tuple[str, ...]:
    """An array of strings (each not ``""`` with ``nonempty``)."""
    return tuple(string(x, item(key, k), nonempty=nonempty) for k, x in enumerate(array(value, key)))


def vector(value: Any, key: str, length: int, *, form: str | None = None, gt: float | None = None,
           ge: float | None = None, lt: float | None = None, le: float | None = None) -> tuple[float, ...]:
    """An array of exactly ``length`` finite numbers within the bounds, as floats. ``form`` names
    the expected layout in the message (``"[x, y, theta]"``)."""
    if form is not None and (not isinstance(value, (list, tuple)) or len(value) != length):
        fail(key, f"must be {form}, got {value!r}")
    items = array(value, key)
    if len(items) != length:
        fail(key, f"must have {length} elements, got {len(items)}")
    return tuple(number(x, item(key, k), gt=gt, ge=ge, lt=lt, le=le) for k, x in enumerate(items))


def numbers(value: Any, key: str, *, gt: float | None = None, ge: float | None = None,
            lt: float | None = None, le: float | None = None) -> np.ndarray:
    """A non-empty array of finite numbers within the bounds, as a 1-D float numpy array."""
    import numpy as np

    items = array(value, key)
    if not items:
        fail(key, "must not be empty")
    return np.array([number(x, item(key, k), gt=gt, ge=ge, lt=lt, le=le) for k, x in enumerate(items)])


def grid(value: Any, key: str, *, columns: int | None = None) -> np.ndarray:
    """A non-empty rectangular 2-D array of finite numbers (nested arrays, or a numeric numpy
    array as read from a file) as a float numpy array; ``columns``: the row length required.
    Element ``[j][i]`` is row j, column i."""
    import numpy as np

    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf" or value.ndim != 2 or value.size == 0:
            fail(key, f"must be a non-empty 2-D numeric array, got dtype {value.dtype} shape {value.shape}")
        a = value.astype(float)
        bad = np.argwhere(~np.isfinite(a))
        if len(bad):
            j, i = bad[0]
            fail(item(item(key, int(j)), int(i)), f"must be a finite number, got {float(a[j, i])!r}")
    else:
        items = array(value, key)
        if not items:
            fail(key, "must not be empty")
        rows = [numbers(row, item(key, j)) for j, row in enumerate(items)]
        widths = sorted({len(row) for row in rows})
        if len(widths) != 1:
            fail(key, f"rows must all have the same length, got lengths {widths}")
        a = np.vstack(rows)
    if columns is not None and a.shape[1] != columns:
        fail(key, f"each row must have {columns} elements, got {a.shape[1]}")
    return a
