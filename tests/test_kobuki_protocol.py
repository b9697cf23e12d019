"""Kobuki protocol: the reference's test vectors, the (v, omega) conversion, every sub-payload."""

import struct

import pytest

from bridge.kobuki import encode_base_control, velocity_to_speed_radius
from bridge.kobuki.commands import (
    CommandId,
    decode_commands,
    get_controller_gain_payload,
    gp_output_payload,
    request_extra_payload,
    set_controller_gain_payload,
    sound_payload,
    sound_sequence_payload,
)
from bridge.kobuki.feedback import (
    UDID,
    BasicSensorData,
    CliffADC,
    ControllerInfo,
    Current,
    DockingIR,
    FirmwareVersion,
    GPInput,
    GyroSample,
    HardwareVersion,
    Inertial,
    RawGyro,
    decode_feedback,
    encode_sub_payload,
)
from bridge.kobuki.framing import checksum, frame, split_sub_payloads
from bridge.kobuki.kinematics import speed_radius_to_velocity
from bridge.kobuki.model import KobukiModel, payload_of


def h(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.mark.parametrize("packet, expected", [
    (lambda: encode_base_control(100, 0), "AA 55 06 01 04 64 00 00 00 67"),
    (lambda: encode_base_control(0, 0), "AA 55 06 01 04 00 00 00 00 03"),
    (lambda: encode_base_control(-100, 0), "AA 55 06 01 04 9C FF 00 00 60"),
    (lambda: encode_base_control(*velocity_to_speed_radius(0.0, 1.0)),
     "AA 55 06 01 04 73 00 01 00 71"),
    (lambda: frame(sound_sequence_payload(0)), "AA 55 03 04 01 00 06"),
    (lambda: frame(request_extra_payload(0x0B)), "AA 55 04 09 02 0B 00 04"),
    (lambda: frame(request_extra_payload()), "AA 55 04 09 02 0B 00 04"),
    (lambda: frame(get_controller_gain_payload()), "AA 55 03 0E 01 00 0C"),
])
def test_reference_vectors(packet, expected):
    assert packet() == h(expected)


def test_checksum_of_a_valid_packet_body_is_zero():
    pkt = encode_base_control(-257, -400)
    assert checksum(pkt[2:]) == 0
    assert checksum(b"") == 0


@pytest.mark.parametrize("v, w, expected", [
    (0.2, 0.0, (200, 0)), (0.0, 1.0, (115, 1)), (0.0, -1.0, (-115, 1)),
    (0.2, 0.5, (257, 400)), (0.2, -0.5, (257, -400)), (-0.2, 0.5, (-257, -400)),
    (-0.2, -0.5, (-257, 400)), (0.0, 0.0, (0, 0)),
    (0.2, 0.00009, (200, 0)),                    # |w| < eps: straight
    (0.00005, 0.3, (34, 1)),                      # |v| < eps: spin
    (0.0005, 1.0, (115, 1)),                      # |R| <= 1 mm: spin
    (0.2, 0.3, (234, 666)),                       # truncation toward zero of R and speed
    (40.0, 0.0, (32767, 0)), (-40.0, 0.0, (-32768, 0)),   # int16 saturation
])
def test_velocity_to_speed_radius_as_kobuki_core(v, w, expected):
    assert velocity_to_speed_radius(v, w) == expected


@pytest.mark.parametrize("bad", [(float("nan"), 0.0), (0.0, float("inf"))])
def test_velocity_to_speed_radius_rejects_non_finite(bad):
    with pytest.raises(ValueError):
        velocity_to_speed_radius(*bad)


@pytest.mark.parametrize("v, w", [(0.2, 0.0), (0.0, 1.0), (0.3, 0.7), (-0.25, 0.4), (0.5, -1.2)])
def test_base_executes_what_was_asked(v, w):
    ve, we = speed_radius_to_velocity(*velocity_to_speed_radius(v, w))
    assert ve == pytest.approx(v, abs=2e-3) and we == pytest.approx(w, abs=1e-2)


@pytest.mark.parametrize("args", [(40000, 0), (0, -40000), (1.5, 0), (True, 0)])
def test_encode_base_control_rejects_out_of_range(args):
    with pytest.raises((ValueError, TypeError)):
        encode_base_control(*args)


def test_every_command_round_trips():
    payload = (sound_payload(1234, 50) + sound_sequence_payload(6) + request_extra_payload(0x03)
               + gp_output_payload(0x01F0) + set_controller_gain_payload(1, 100000, 100, 2000)
               + get_controller_gain_payload()
               + bytes([1, 4]) + struct.pack("<hh", -300, 250))
    cmds, problems = decode_commands(payload)
    assert problems == []
    assert [(c.id, c.fields) for c in cmds] == [
        (CommandId.SOUND, {"note": 1234, "duration_ms": 50}),
        (CommandId.SOUND_SEQUENCE, {"sequence": 6}),
        (CommandId.REQUEST_EXTRA, {"flags": 3}),
        (CommandId.GP_OUTPUT, {"word": 0x01F0}),
        (CommandId.SET_CONTROLLER_GAIN, {"type": 1, "p": 100000, "i": 100, "d": 2000}),
        (CommandId.GET_CONTROLLER_GAIN, {}),
        (CommandId.BASE_CONTROL, {"speed_mm_s": -300, "radius_mm": 250}),
    ]


def test_unknown_and_wrong_length_commands_are_skipped_by_length():
    payload = bytes([99, 3, 1, 2, 3]) + bytes([1, 2, 0, 0]) + bytes([4, 1, 2])
    cmds, problems = decode_commands(payload)
    assert [c.id for c in cmds] == [CommandId.SOUND_SEQUENCE]
    assert len(problems) == 2


ALL_FEEDBACK = [
    BasicSensorData(65535, 1, 2, 4, 65000, 12, -5, 7, 1, 2, 165, 1),
    DockingIR(1, 2, 3), Inertial(-17999, 1234), CliffADC(0x55AA, 3, 4095), Current(5, 6),
    HardwareVersion(4, 0, 1), FirmwareVersion(0, 2, 1),
    RawGyro(9, (GyroSample(1, -2, 3), GyroSample(-4, 5, -6), GyroSample(7, 8, 9))),
    GPInput(0x000F, (1, 2, 3, 4095)), UDID(1, 2, 0xFFFFFFFF), ControllerInfo(1, 100000, 100, 2000),
]


def test_every_feedback_sub_payload_round_trips():
    payload = b"".join(encode_sub_payload(i) for i in ALL_FEEDBACK)
    fb = decode_feedback(payload)
    assert fb.problems == [] and fb.unknown_ids == []
    got = [fb.basic, fb.docking_ir, fb.inertial, fb.cliff_adc, fb.current, fb.hardware,
           fb.firmware, fb.gyro, fb.gp_input, fb.udid, fb.controller]
    assert got == ALL_FEEDBACK
    assert [len(d) for _, d in split_sub_payloads(payload)][:7] == [15, 3, 7, 6, 2, 4, 4]
    assert str(fb.firmware) == "1.2.0"
    assert fb.basic.battery_v == pytest.approx(16.5)


def test_streamed_packet_is_len_0x4d_with_the_usual_ids():
    payload = payload_of(KobukiModel().stream_items())
    assert len(payload) == 0x4D
    assert [i for i, _ in split_sub_payloads(payload)] == [1, 3, 4, 5, 6, 13, 16]


def test_feedback_skips_unknown_ids_and_reports_bad_lengths():
    basic = encode_sub_payload(ALL_FEEDBACK[0])
    payload = bytes([42, 5, 1, 2, 3, 4, 5]) + basic + bytes([4, 3, 0, 0, 0]) + bytes([200, 0])
    fb = decode_feedback(payload)
    assert fb.basic == ALL_FEEDBACK[0]
    assert fb.unknown_ids == [42, 200]
    assert fb.inertial is None and len(fb.problems) == 1


def test_truncated_feedback_never_raises():
    payload = b"".join(encode_sub_payload(i) for i in ALL_FEEDBACK[:3])
    for cut in range(len(payload)):
        fb = decode_feedback(payload[:cut])
        assert isinstance(fb.problems, list)
    fb = decode_feedback(payload[:-2])
    assert fb.basic is not None and fb.problems


def test_gyro_length_must_be_2_plus_6n():
    fb = decode_feedback(bytes([13, 5, 0, 3, 0, 0, 0]))
    assert fb.gyro is None and fb.problems
