"""Odometry from the emulated base: wraparound of encoders, timestamps and gyro; accuracy; limiter."""

import math

import pytest

from bridge.acceleration_limiter import AccelerationLimiter, LimiterConfig
from bridge.kobuki.emulator import wrap_config
from bridge.kobuki.feedback import BasicSensorData, Inertial
from bridge.kobuki.kinematics import TICKS_PER_M, velocity_to_speed_radius
from bridge.kobuki.model import KobukiModel, ModelConfig
from bridge.kobuki.odometry import DiffDriveOdometry, angle_delta_cdeg, wrap16


def drive(model, odo, segments, period=0.02):
    """Run (v, omega, seconds) segments through the model, feeding the odometry every period."""
    t = model.t
    items = model.stream_items()
    odo.update(items[0], items[2])
    for v, w, dur in segments:
        model.set_command(*velocity_to_speed_radius(v, w))
        for _ in range(round(dur / period)):
            t += period
            model.advance_to(t)
            items = model.stream_items()
            odo.update(items[0], items[2])
    return model.truth()


def test_wrap16():
    assert wrap16(5 - 65530) == 11 and wrap16(65530 - 5) == -11 and wrap16(0x8000) == -0x8000
    assert angle_delta_cdeg(-17990, 17990) == 20 and angle_delta_cdeg(17990, -17990) == -20
    assert angle_delta_cdeg(-32000, 32000) == 1536  # int16-wrapping firmware also handled


def test_first_sample_only_initialises():
    odo = DiffDriveOdometry()
    step = odo.update(BasicSensorData(100, left_encoder=5000, right_encoder=60000), Inertial(1234))
    assert step.initialised and (odo.x, odo.y, odo.theta) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("v", [0.3, -0.3])
def test_encoder_and_timestamp_wraparound_forward_and_back(v):
    model = KobukiModel(wrap_config())
    odo = DiffDriveOdometry()
    x, y, _ = drive(model, odo, [(v, 0.0, 2.0)])
    assert abs(model.distance * TICKS_PER_M) > 600      # both encoders crossed 0 / 0xFFFF
    assert model.timestamp_ms() < 2000                   # the timestamp wrapped too
    assert odo.x == pytest.approx(x, abs=2e-4) and odo.y == pytest.approx(y, abs=2e-4)
    assert odo.v == pytest.approx(v, rel=2e-2)          # one sample: +-1 tick in 20 ms


def test_gyro_heading_wraps_at_180_degrees_and_is_zeroed_on_the_first_reading():
    model = KobukiModel(wrap_config())                  # gyro starts at 179.5 deg
    odo = DiffDriveOdometry()
    _, _, th = drive(model, odo, [(0.0, 1.0, 1.0)])
    assert model.angle_cdeg() < 0                        # the firmware angle wrapped
    assert odo.theta == pytest.approx(th, abs=2e-4)
    assert odo.omega == pytest.approx(1.0, rel=1e-2)


@pytest.mark.parametrize("heading, tol", [("gyro", 1e-3), ("encoders", 1.5e-3)])
def test_square_path_matches_ground_truth(heading, tol):
    model = KobukiModel(ModelConfig(left_encoder=65000, right_encoder=100))
    odo = DiffDriveOdometry(heading=heading)
    side = [(0.25, 0.0, 10.0), (0.0, math.pi / 4, 2.0)]
    x, y, th = drive(model, odo, side * 4)
    assert math.hypot(odo.x - x, odo.y - y) < tol
    assert abs(math.remainder(odo.theta - th, 2 * math.pi)) < 1e-3


def test_arcs_match_ground_truth():
    model = KobukiModel()
    odo = DiffDriveOdometry()
    x, y, th = drive(model, odo, [(0.3, 0.6, 5.0), (0.2, -0.9, 4.0), (-0.1, 0.3, 3.0)])
    assert math.hypot(odo.x - x, odo.y - y) < 1e-3


def test_missing_gyro_sample_is_caught_up_by_the_next():
    model = KobukiModel()
    odo = DiffDriveOdometry()
    items = model.stream_items()
    odo.update(items[0], items[2])
    model.set_command(*velocity_to_speed_radius(0.0, 1.0))
    for k in range(1, 51):
        model.advance_to(k * 0.02)
        items = model.stream_items()
        odo.update(items[0], None if k % 7 == 0 else items[2])
    assert odo.theta == pytest.approx(1.0, abs=1e-3)


def test_missed_packets_are_counted_from_timestamps():
    odo = DiffDriveOdometry(heading="encoders")
    odo.update(BasicSensorData(0))
    assert odo.update(BasicSensorData(20)).missed_packets == 0
    assert odo.update(BasicSensorData(100)).missed_packets == 3


def test_implausible_jump_is_ignored_then_accepted_when_it_persists():
    odo = DiffDriveOdometry(heading="encoders")
    odo.update(BasicSensorData(0, left_encoder=100, right_encoder=100))
    assert odo.update(BasicSensorData(20, left_encoder=9000, right_encoder=100)).rejected
    step = odo.update(BasicSensorData(40, left_encoder=110, right_encoder=110))
    assert not step.rejected and odo.x == pytest.approx(10 / TICKS_PER_M, rel=1e-3)
    for k in range(3):
        odo.update(BasicSensorData(60 + 20 * k, left_encoder=30000, right_encoder=30000))
    assert odo.rejected_samples == 4
    assert not odo.update(BasicSensorData(140, left_encoder=30010, right_encoder=30010)).initialised


def test_acceleration_limiter_as_kobuki_core():
    lim = AccelerationLimiter(LimiterConfig())
    assert lim.limit(0.5, 2.0, 0.0) == (0.0, 0.0)        # first call: no elapsed time
    v, w = lim.limit(0.5, 2.0, 0.1)
    assert v == pytest.approx(0.05) and w == pytest.approx(0.35)
    for k in range(2, 20):
        v, w = lim.limit(0.5, 2.0, 0.1 * k)
    assert (v, w) == (0.5, 2.0)
    v, w = lim.limit(-0.5, 0.0, 2.0)                     # deceleration bound 0.6 m/s^2, 4.2 rad/s^2
    assert v == pytest.approx(0.5 - 0.06) and w == pytest.approx(2.0 - 0.42)


def test_update_counts_is_update_on_the_numbers():
    # the simulated world feeds the numbers without the records: the same steps and poses,
    # through baselines, a missing gyro, wraps, a rejected jump and its re-baseline
    a, b = DiffDriveOdometry(), DiffDriveOdometry()
    samples = [(65530, 65500, 10, 17990), (14, 65520, 40, None), (34, 2, 75, -17995),
               (54, 30, 95, -17950), (74, 9000, 95, -17900), (94, 9020, 120, -17850),
               (114, 9040, 140, -17800), (134, 9060, 160, -17790), (154, 9100, 200, -17700)]
    for stamp, left, right, angle in samples:
        step = a.update(BasicSensorData(timestamp_ms=stamp, left_encoder=left,
                                        right_encoder=right),
                        None if angle is None else Inertial(angle, 0))
        ds, dtheta, dt, missed, initialised, rejected = b.update_counts(stamp, left, right, angle)
        assert (step.ds, step.dtheta, step.dt, step.missed_packets, step.initialised,
                step.rejected) == (ds, dtheta, dt, missed, initialised, rejected)
        assert (step.v, step.omega) == ((0.0, 0.0) if initialised else (b.v, b.omega))
        assert (a.x, a.y, a.theta, a.v, a.omega) == (b.x, b.y, b.theta, b.v, b.omega)
    assert a.rejected_samples == b.rejected_samples == 3
