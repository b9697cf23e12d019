"""Command sub-payloads (host to base): encoders for every command, and a decoder used by the emulator.

Ids and data lengths: 1 BaseControl (4), 3 Sound (3), 4 SoundSequence (1), 9 RequestExtra (2),
12 General Purpose Output (2), 13 SetControllerGain (13), 14 GetControllerGain (1).
All multi-byte fields little-endian.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from .framing import frame, split_sub_payloads, sub_payload

INT16_MIN, INT16_MAX = -0x8000, 0x7FFF


class CommandId(IntEnum):
    """Command sub-payload ids."""

    BASE_CONTROL = 1
    SOUND = 3
    SOUND_SEQUENCE = 4
    REQUEST_EXTRA = 9
    GP_OUTPUT = 12
    SET_CONTROLLER_GAIN = 13
    GET_CONTROLLER_GAIN = 14


COMMAND_LENGTHS: dict[int, int] = {
    CommandId.BASE_CONTROL: 4, CommandId.SOUND: 3, CommandId.SOUND_SEQUENCE: 1,
    CommandId.REQUEST_EXTRA: 2, CommandId.GP_OUTPUT: 2, CommandId.SET_CONTROLLER_GAIN: 13,
    CommandId.GET_CONTROLLER_GAIN: 1,
}


class SoundSequence(IntEnum):
    """Built-in sound sequences of SoundSequence (id 4)."""

    ON = 0
    OFF = 1
    RECHARGE = 2
    BUTTON = 3
    ERROR = 4
    CLEANING_START = 5
    CLEANING_END = 6


class ExtraFlag(IntEnum):
    """RequestExtra (id 9) flags."""

    HARDWARE_VERSION = 0x01
    FIRMWARE_VERSION = 0x02
    UDID = 0x08


GPO_POWER_RAILS = 0x00F0  # keep these set when changing LEDs or digital outputs


def _int16(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if not INT16_MIN <= value <= INT16_MAX:
        raise ValueError(f"{name}={value} is outside int16")
    return value


def _uint(name: str, value: int, bits: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if not 0 <= value < (1 << bits):
        raise ValueError(f"{name}={value} is outside uint{bits}")
    return value


def base_control_payload(speed_mm_s: int, radius_mm: int) -> bytes:
    """Sub-payload of BaseControl: int16 speed (mm/s), int16 radius (mm; + = centre on the left)."""
    return sub_payload(CommandId.BASE_CONTROL, struct.pack(
        "<hh", _int16("speed_mm_s", speed_mm_s), _int16("radius_mm", radius_mm)))


def encode_base_control(speed_mm_s: int, radius_mm: int) -> bytes:
    """Whole BaseControl packet; radius 0 = straight, 1 = spin in place (speed = wheel mm/s)."""
    return frame(base_control_payload(speed_mm_s, radius_mm))


def sound_payload(note: int, duration_ms: int) -> bytes:
    """Sound (id 3): uint16 note (period, 1 / (f * 2.75 us)), uint8 duration (ms)."""
    return sub_payload(CommandId.SOUND, struct.pack(
        "<HB", _uint("note", note, 16), _uint("duration_ms", duration_ms, 8)))


def sound_sequence_payload(sequence: int) -> bytes:
    """SoundSequence (id 4): one of SoundSequence (0..6)."""
    if not 0 <= int(sequence) <= 6:
        raise ValueError(f"sound sequence {sequence} is not 0..6")
    return sub_payload(CommandId.SOUND_SEQUENCE, bytes([int(sequence)]))


def request_extra_payload(flags: int = ExtraFlag.HARDWARE_VERSION | ExtraFlag.FIRMWARE_VERSION
                          | ExtraFlag.UDID) -> bytes:
    """RequestExtra (id 9): uint16 flags (0x01 hw version, 0x02 fw version, 0x08 UDID)."""
    return sub_payload(CommandId.REQUEST_EXTRA, struct.pack("<H", _uint("flags", int(flags), 16)))


def gp_output_payload(word: int) -> bytes:
    """General Purpose Output (id 12): the whole word (0x000F digital out, 0x00F0 rails, 0x0F00 LEDs)."""
    return sub_payload(CommandId.GP_OUTPUT, struct.pack("<H", _uint("word", word, 16)))


def set_controller_gain_payload(kind: int, p: int, i: int, d: int) -> bytes:
    """SetControllerGain (id 13): uint8 type (0 default, 1 user), uint32 P, I, D (x1000)."""
    return sub_payload(CommandId.SET_CONTROLLER_GAIN, struct.pack(
        "<BIII", _uint("type", kind, 8), _uint("p", p, 32), _uint("i", i, 32), _uint("d", d, 32)))


def get_controller_gain_payload() -> bytes:
    """GetControllerGain (id 14): one reserved byte."""
    return sub_payload(CommandId.GET_CONTROLLER_GAIN, b"\x00")


@dataclass(frozen=True)
class CommandSubPayload:
    """One decoded command sub-payload: its id and its fields by name."""

    id: int
    fields: dict


def decode_commands(payload: bytes) -> tuple[list[CommandSubPayload], list[str]]:
    """Decode every command sub-payload of a packet payload.

    Returns ``(commands, problems)``: unknown ids are skipped by length and reported, a known id
    with the wrong length is reported and skipped, a truncated tail ends the decoding.
    """
    out: list[CommandSubPayload] = []
    problems: list[str] = []
    try:
        for sub_id, data in split_sub_payloads(payload):
            want = COMMAND_LENGTHS.get(sub_id)
            if want is None:
                problems.append(f"unknown command id {sub_id} ({len(data)} bytes) skipped")
                continue
            if len(data) != want:
                problems.append(f"command id {sub_id} with {len(data)} bytes, expected {want}")
                continue
            out.append(CommandSubPayload(sub_id, _command_fields(sub_id, data)))
    except ValueError as exc:
        problems.append(f"malformed command payload: {exc}")
    return out, problems


def _command_fields(sub_id: int, data: bytes) -> dict:
    if sub_id == CommandId.BASE_CONTROL:
        speed, radius = struct.unpack("<hh", data)
        return {"speed_mm_s": speed, "radius_mm": radius}
    if sub_id == CommandId.SOUND:
        note, duration = struct.unpack("<HB", data)
        return {"note": note, "duration_ms": duration}
    if sub_id == CommandId.SOUND_SEQUENCE:
        return {"sequence": data[0]}
    if sub_id == CommandId.REQUEST_EXTRA:
        return {"flags": struct.unpack("<H", data)[0]}
    if sub_id == CommandId.GP_OUTPUT:
        return {"word": struct.unpack("<H", data)[0]}
    if sub_id == CommandId.SET_CONTROLLER_GAIN:
        kind, p, i, d = struct.unpack("<BIII", data)
        return {"type": kind, "p": p, "i": i, "d": d}
    return {}  # GetControllerGain: reserved byte only
