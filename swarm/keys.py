"""Zenoh key expressions of a fleet: everything of robot N lives under ``swarm/<fleet>/<N>/``.

One prefix per robot keeps the access-control policy to one rule per robot (robot N may put only
under ``swarm/<fleet>/N/**``) and lets a subscriber pick one topic of every robot with a single
wildcard (``swarm/<fleet>/*/state``). Topics (docs/protocol.md):

    state        agent gossip to the peers (wire.State), every control step
    cmd          agent to its drive layer (wire.Cmd), every control step
    pose         drive layer to its agent (wire.Pose), at the sensor rate
    fix          external position fix to the drive layer (wire.Fix)
    status       diagnostics of the agent (wire.Status, role "agent"), about 1 Hz
    drive_status diagnostics of the drive layer (wire.Status, role "drive"), about 1 Hz
    event        drive-layer events (wire.Event): bumper, cliff, wheel drop, watchdog
    beacon       agent's fleet-wide beacon (wire.Beacon: P, r_i, w_i), about 1 Hz
    alive/agent  liveliness token of the agent process
    alive/drive  liveliness token of the drive process (bridge or simworld)

The simulated world (``simworld serve``), which is no robot, publishes its own status (wire.Status,
role "world", header id ``WORLD_ID``) on ``swarm/<fleet>/world/world_status`` (``world_status``):
outside every robot's prefix, so no robot may put it under the fleet's access-control policy, and
not matched by ``every(fleet, "status")`` (its last chunk is not ``status``).

With local gossip (docs/fleet.md, "Local gossip") the state carries the spatial tile of its
point P as one more chunk, ``swarm/<fleet>/<N>/state/<ix>_<iy>`` (``state_key``): a subscriber
selects a tile of every robot with ``swarm/<fleet>/*/state/<ix>_<iy>`` (``tile_states``), and
``every(fleet, "state")`` (``swarm/<fleet>/*/state/**``) still matches both forms.
"""

from __future__ import annotations

import functools
import re

PREFIX = "swarm"
TOPICS = ("state", "cmd", "pose", "fix", "status", "drive_status", "event", "beacon")
ROLES = ("agent", "drive")
_FLEET = re.compile(r"[A-Za-z0-9_-]{1,64}")  # used with fullmatch: "$" would take a final "\n"
#: A robot id in a key: ASCII decimal digits, no leading zero (``str.isdigit`` also takes "³" and
#: "٣", which ``int`` refuses or reads as 3).
_ROBOT = re.compile(r"0|[1-9][0-9]{0,9}")
#: A tile chunk ``<ix>_<iy>``: two decimal integers, optionally negative, no leading zero, no
#: "-0", at most 7 digits each (``MAX_TILE``).
_TILE = re.compile(r"(0|-?[1-9][0-9]{0,6})_(0|-?[1-9][0-9]{0,6})")
#: Largest |tile index| a key may carry.
MAX_TILE = 9_999_999


def check_fleet(fleet: str) -> str:
    """``fleet`` if it is a valid fleet name (letters, digits, '_' and '-', 1-64 characters)."""
    if not isinstance(fleet, str) or not _FLEET.fullmatch(fleet):
        raise ValueError(f"fleet: {fleet!r} is not a valid name (letters, digits, '_', '-')")
    return fleet


def _known(what: str, name: str, allowed: tuple[str, ...]) -> None:
    if name not in allowed:
        raise ValueError(f"unknown {what} {name!r} (one of {', '.join(allowed)})")


def robot_prefix(fleet: str, robot: int) -> str:
    """``swarm/<fleet>/<robot>``: everything robot ``robot`` publishes is below it."""
    return f"{PREFIX}/{check_fleet(fleet)}/{int(robot)}"


def topic(fleet: str, robot: int, name: str) -> str:
    """Key of topic ``name`` of robot ``robot``."""
    _known("topic", name, TOPICS)
    return f"{robot_prefix(fleet, robot)}/{name}"


def every(fleet: str, name: str) -> str:
    """Key expression matching topic ``name`` of every robot of the fleet (for "state", tiled
    keys included: ``swarm/<fleet>/*/state/**``)."""
    _known("topic", name, TOPICS)
    tail = "/**" if name == "state" else ""
    return f"{PREFIX}/{check_fleet(fleet)}/*/{name}{tail}"


def tile_chunk(tile: tuple[int, int]) -> str:
    """The key chunk ``<ix>_<iy>`` of tile ``tile`` (ValueError beyond ``MAX_TILE``)."""
    ix, iy = (int(v) for v in tile)
    if abs(ix) > MAX_TILE or abs(iy) > MAX_TILE:
        raise ValueError(f"tile: {tile!r} beyond +-{MAX_TILE}")
    return f"{ix}_{iy}"


def parse_tile(chunk: str) -> tuple[int, int] | None:
    """The tile of a key chunk ``<ix>_<iy>``, or None when it is not one. Never raises."""
    m = _TILE.fullmatch(str(chunk))
    if m is None:
        return None
    return int(m.group(1)), int(m.group(2))


def state_key(fleet: str, robot: int, tile: tuple[int, int] | None) -> str:
    """Key of robot ``robot``'s state: tiled (local gossip) or plain (``tile`` None)."""
    key = topic(fleet, robot, "state")
    return key if tile is None else f"{key}/{tile_chunk(tile)}"


def tile_states(fleet: str, tile: tuple[int, int]) -> str:
    """Key expression matching the state of every robot published in tile ``tile``."""
    return f"{PREFIX}/{check_fleet(fleet)}/*/state/{tile_chunk(tile)}"


def state_tile(key: str) -> tuple[int, int] | None:
    """The tile chunk of a tiled state key, or None (a plain key or not a state key). Memoised
    per key string (``_state_tile``): every receiver parses the same keys every period."""
    key = str(key)
    return _state_tile(key) if len(key) <= MEMO_KEY_CHARS else _state_tile.__wrapped__(key)


#: Key strings whose parse is remembered (the newest; a flood of other keys only evicts).
PARSE_MEMO = 8192
#: Keys longer than this are parsed without being remembered (no key of this layout is: a
#: flood of long keys must not hold memory).
MEMO_KEY_CHARS = 160


@functools.lru_cache(maxsize=PARSE_MEMO)
def _state_tile(key: str) -> tuple[int, int] | None:
    parts = key.split("/")
    if len(parts) != 5 or parts[3] != "state":
        return None
    return parse_tile(parts[4])


#: The header id of the world's status (it is no robot; its key has no robot id).
WORLD_ID = 0


def world_status(fleet: str) -> str:
    """Key of the simulated world's own status: ``swarm/<fleet>/world/world_status``."""
    return f"{PREFIX}/{check_fleet(fleet)}/world/world_status"


def alive(fleet: str, robot: int, role: str) -> str:
    """Liveliness token key of process ``role`` ("agent" or "drive") of robot ``robot``."""
    _known("role", role, ROLES)
    return f"{robot_prefix(fleet, robot)}/alive/{role}"


def every_alive(fleet: str, role: str) -> str:
    """Key expression matching the liveliness tokens of ``role`` of every robot."""
    _known("role", role, ROLES)
    return f"{PREFIX}/{check_fleet(fleet)}/*/alive/{role}"


def parse(key: str) -> tuple[str, int, str] | None:
    """(fleet, robot, topic) of a key of this layout ("alive/agent" style topics and tiled
    states, ``state/<ix>_<iy>``, included), or None when ``key`` is not one (wrong prefix, robot
    not an ASCII decimal integer without a leading zero, unknown topic, bad tile chunk). Never
    raises: subscriber callbacks call it on any key. Memoised per key string (``_parse``)."""
    key = str(key)
    return _parse(key) if len(key) <= MEMO_KEY_CHARS else _parse.__wrapped__(key)


@functools.lru_cache(maxsize=PARSE_MEMO)
def _parse(key: str) -> tuple[str, int, str] | None:
    parts = key.split("/")
    if len(parts) not in (4, 5) or parts[0] != PREFIX or not _FLEET.fullmatch(parts[1]):
        return None
    robot = parts[2]
    if not _ROBOT.fullmatch(robot):
        return None
    if len(parts) == 5 and parts[3] == "state":
        return (parts[1], int(robot), "state") if parse_tile(parts[4]) is not None else None
    rest = "/".join(parts[3:])
    if rest not in TOPICS and rest not in tuple(f"alive/{r}" for r in ROLES):
        return None
    return parts[1], int(robot), rest
