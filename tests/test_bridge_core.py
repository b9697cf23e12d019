"""Drive core: watchdog decisions, command shaping, pose and radius (pure, with made-up times)."""

import math

import pytest

from bridge.config import load_config, load_ros2_config
from bridge.core import CoreConfig
from bridge.kobuki.drive_core import KobukiDriveCore
from bridge.kobuki.feedback import BasicSensorData, Feedback, FirmwareVersion, Inertial
from bridge.kobuki.kinematics import TICKS_PER_M
from bridge.kobuki.settings import KobukiSettings
from bridge.link import AgentCommand, LoopbackLink, PositionFix
from bridge.zenoh_link import LinkUnavailable, open_link
from swarm.validation import BridgeConfigError


def fb(t_ms=0, left=0, right=0, angle=0, **bits):
    return Feedback(basic=BasicSensorData(t_ms, left_encoder=left, right_encoder=right, **bits),
                    inertial=Inertial(angle, 0))


def ready_core(**cfg):
    core = KobukiDriveCore(CoreConfig(**cfg))
    core.on_device("connected", "test", 0.0)
    core.on_feedback(fb(), 0.01)
    return core


def test_stops_until_the_first_command_and_drives_after_it():
    core = ready_core()
    assert core.wire_command(0.02) == (0, 0)
    assert "awaiting_command" in core.stop_reasons(0.02)
    assert core.set_agent(AgentCommand(0.2, 0.0, 0.05), True, 0.05)
    assert core.wire_command(0.05) == (200, 0)


def test_command_timeout_fires_at_the_deadline():
    core = ready_core(command_timeout_s=0.5)
    core.set_agent(AgentCommand(0.2, 0.5, 1.0), True, 1.0)
    assert core.command_deadline() == 1.5
    assert core.wire_command(1.5) == (257, 400)
    assert core.wire_command(1.5001) == (0, 0)
    assert core.stop_reasons(1.6) == ("command_timeout",)
    core.set_agent(AgentCommand(0.2, 0.5, 1.7), True, 1.7)
    assert core.wire_command(1.7) == (257, 400)


def test_agent_lost_stops_and_needs_a_fresh_command():
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    assert core.set_agent(AgentCommand(0.2, 0.0, 1.0), False, 1.1)
    assert core.wire_command(1.1) == (0, 0)
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.2)        # back, but no new command
    assert core.stop_reasons(1.2) == ("awaiting_fresh_command",)
    core.set_agent(AgentCommand(0.2, 0.0, 1.25), True, 1.25)
    assert core.wire_command(1.25) == (200, 0)


@pytest.mark.parametrize("kind, bits", [("bumper", 2), ("cliff", 4), ("wheel_drop", 1)])
def test_safety_sensors_stop_report_and_latch_until_a_fresh_command(kind, bits):
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.drain_events()
    core.on_feedback(fb(20, **{kind: bits}), 1.02)
    assert core.wire_command(1.02) == (0, 0)
    ev = core.drain_events()
    assert (kind, ev[0][1]) == ev[0] and ev[0][1].startswith("active")
    assert ("stop", kind) in ev
    core.on_feedback(fb(40), 1.04)
    assert core.stop_reasons(1.04) == ("awaiting_fresh_command",)
    assert (kind, "released") in core.drain_events()
    core.set_agent(AgentCommand(0.2, 0.0, 1.05), True, 1.05)
    assert core.wire_command(1.05) == (200, 0)


def test_safety_stop_can_be_disabled_but_is_still_reported():
    core = ready_core(stop_on_bumper=False)
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.on_feedback(fb(20, bumper=1), 1.02)
    assert core.wire_command(1.02) == (200, 0)
    assert ("bumper", "active: right") in core.drain_events()


@pytest.mark.parametrize("state", ["stall", "error", "lost"])
def test_device_trouble_stops_until_streaming_again_and_a_fresh_command(state):
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.on_device(state, "x", 1.01)
    assert core.wire_command(1.01) == (0, 0) and "device" in core.stop_reasons(1.01)
    if state == "stall":
        core.on_device("alive", "x", 1.2)
    else:
        core.on_device("connected", "x", 1.2)
        assert "device" in core.stop_reasons(1.2)          # connected but not streaming yet
        core.on_feedback(fb(5000, 777, 777), 1.22)         # re-baselines, no jump
        assert core.odometry.x == 0.0
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.23)
    assert core.stop_reasons(1.23) == ("awaiting_fresh_command",)
    core.set_agent(AgentCommand(0.2, 0.0, 1.24), True, 1.24)
    assert core.wire_command(1.24) == (200, 0)


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.0, math.inf), ("fast", 0.0), (None, 1.0)])
def test_bad_commands_are_rejected_counted_and_stop(bad):
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.set_agent(AgentCommand(bad[0], bad[1], 1.1), True, 1.1)
    assert core.wire_command(1.1) == (0, 0)
    assert core.stats.rejected_commands == 1
    assert any(k == "rejected_command" for k, _ in core.drain_events())
    core.set_agent(AgentCommand(0.1, 0.0, 1.2), True, 1.2)
    assert core.wire_command(1.2) == (100, 0)


def test_commands_are_clamped_to_the_limits():
    core = ready_core(max_v=0.5, max_omega=1.0)
    core.set_agent(AgentCommand(3.0, 0.0, 1.0), True, 1.0)
    assert core.wire_command(1.0) == (500, 0)
    core.set_agent(AgentCommand(0.0, -9.0, 1.1), True, 1.1)
    assert core.wire_command(1.1) == (-115, 1)
    assert core.stats.clamped_commands == 2


def test_limiter_ramps_but_safety_stops_bypass_it():
    core = ready_core(accel_limit=True)
    core.set_agent(AgentCommand(0.5, 0.0, 1.0), True, 1.0)
    assert core.wire_command(1.0) == (0, 0)
    assert core.wire_command(1.1) == (50, 0)
    core.set_agent(AgentCommand(0.5, 0.0, 1.2), True, 1.2)
    assert core.wire_command(1.2) in ((99, 0), (100, 0))
    core.set_agent(AgentCommand(0.5, 0.0, 1.2), False, 1.21)
    assert core.wire_command(1.21) == (0, 0)


def test_firmware_major_version_must_match():
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.on_feedback(Feedback(firmware=FirmwareVersion(0, 0, 2)), 1.01)
    assert "firmware" in core.stop_reasons(1.01)


def test_the_kobuki_settings_choose_the_firmware_and_the_heading_source():
    core = KobukiDriveCore(CoreConfig(), KobukiSettings(heading="encoders", firmware_major=None))
    assert core.odometry.heading == "encoders"
    core.on_device("connected", "test", 0.0)
    core.on_feedback(fb(), 0.01)
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.on_feedback(Feedback(firmware=FirmwareVersion(0, 0, 2)), 1.01)  # any major: None
    assert core.stop_reasons(1.01) == ()
    assert KobukiDriveCore().odometry.heading == "gyro"
    with pytest.raises(ValueError, match="heading source"):
        KobukiDriveCore(CoreConfig(), KobukiSettings(heading="compass"))


def test_radius_grows_with_distance_and_a_fix_resets_it():
    core = ready_core(r0=0.05, drift_per_m=0.02, r_max=0.2)
    ticks = round(TICKS_PER_M)                              # 1 m in 10 samples
    for k in range(1, 11):
        pose = core.on_feedback(fb(20 * k, ticks * k // 10, ticks * k // 10), 0.01 + 0.02 * k)
    assert pose.x == pytest.approx(1.0, abs=1e-3) and pose.radius == pytest.approx(0.07, abs=1e-4)
    assert pose.v == pytest.approx(5.0, rel=1e-2)
    core.apply_fix(PositionFix(3.0, 4.0, math.nan, 0.01), 0.3)
    pose = core.on_feedback(fb(240, ticks, ticks), 0.31)
    assert (pose.x, pose.y, pose.radius) == (3.0, 4.0, 0.05)
    for k in range(1, 101):
        pose = core.on_feedback(fb(240 + 20 * k, ticks + ticks * k // 10,
                                   ticks + ticks * k // 10), 0.31 + 0.02 * k)
    assert pose.radius == 0.2 and pose.x == pytest.approx(13.0, abs=1e-2)
    assert not core.apply_fix(PositionFix(math.nan, 0, 0, 0.1), 1.0)
    assert not core.apply_fix(PositionFix(0, 0, 0, -1.0), 1.0)
    assert core.stats.rejected_fixes == 2


def test_initial_pose_and_heading_of_a_fix():
    core = ready_core(initial_pose=(1.0, 2.0, math.pi / 2))
    ticks = round(TICKS_PER_M / 10)                         # 0.1 m
    pose = core.on_feedback(fb(20, ticks, ticks), 0.03)
    assert pose.x == pytest.approx(1.0, abs=1e-6) and pose.y == pytest.approx(2.1, abs=1e-4)
    core.apply_fix(PositionFix(0.0, 0.0, 0.0, 0.1), 0.04)
    pose = core.on_feedback(fb(40, 2 * ticks, 2 * ticks), 0.05)
    assert pose.x == pytest.approx(0.1, abs=1e-4) and pose.theta == pytest.approx(0.0, abs=1e-9)


def test_shutdown_stops_for_good():
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.shutdown()
    core.set_agent(AgentCommand(0.2, 0.0, 1.1), True, 1.1)
    assert core.wire_command(1.1) == (0, 0) and core.stop_reasons(1.1)[0] == "shutdown"


def test_loopback_link_waits_for_new_commands():
    link = LoopbackLink()
    assert not link.wait_for_command(0.01)
    link.send_command(0.1, 0.2)
    assert link.wait_for_command(0.0)
    assert link.latest_command()[:2] == (0.1, 0.2)
    assert not link.wait_for_command(0.01)
    link.give_fix(1.0, 2.0)
    assert link.take_fix()[:2] == (1.0, 2.0) and link.take_fix() is None


def test_open_link_needs_a_fleet():
    class Args:
        robot = 4
    with pytest.raises(LinkUnavailable, match="fleet: missing"):
        open_link(Args())


def test_config_file_and_overrides(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text('device = "/dev/ttyUSB1"\n[kobuki]\ncommand_timeout_s = 0.3\naccel_limit = true\n'
                 'linear_accel = 0.4\ninitial_pose = [1, 2, 0.5]\nfirmware_major = -1\n')
    cfg = load_config(p, {"r0": 0.1, "heading": None})
    assert cfg.device == "/dev/ttyUSB1" and cfg.core.command_timeout_s == 0.3
    assert cfg.core.accel_limit and cfg.core.limiter.linear_accel == 0.4
    assert cfg.core.initial_pose == (1.0, 2.0, 0.5) and cfg.kobuki.firmware_major is None
    assert cfg.core.r0 == 0.1 and cfg.kobuki.heading == "gyro"
    p.write_text("max_speed = 3\n")
    with pytest.raises(ValueError, match="max_speed"):
        load_config(p)
    p.write_text('r0 = "big"\n')
    with pytest.raises(ValueError, match="r0"):
        load_config(p)


def test_the_kobuki_only_settings_are_read_into_kobuki_settings(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text('[kobuki]\nheading = "encoders"\nfirmware_major = 2\n')
    cfg = load_config(p)
    assert cfg.kobuki == KobukiSettings(heading="encoders", firmware_major=2)
    assert load_config(p, {"heading": "gyro"}).kobuki.heading == "gyro"  # swarm-bridge kobuki --heading
    assert not hasattr(cfg.core, "heading") and not hasattr(cfg.core, "firmware_major")
    for bad, key in (('heading = "compass"', "heading"), ("heading = 1", "heading"),
                     ('firmware_major = "1"', "firmware_major")):
        p.write_text(f"[kobuki]\n{bad}\n")
        with pytest.raises(BridgeConfigError) as err:
            load_config(p)
        assert err.value.key == key and err.value.file == str(p), str(err.value)
    p.write_text('fleet = "x"\n[ros2]\nfirmware_major = 1\n')
    with pytest.raises(BridgeConfigError, match="firmware_major"):
        load_ros2_config(p)
    assert not hasattr(load_ros2_config(None), "kobuki")


# -- command age on the core's own clock (issue 18) -------------------------------------------

@pytest.mark.parametrize("stamp", [1.7e9, 1e300, 100.3, -1e9, 90.0],
                         ids=["wall-clock", "far-future", "future", "far-past", "past"])
def test_a_command_cannot_drive_past_the_timeout_whatever_its_stamp(stamp):
    """The core counts a command's age from when it took it (``now``) or from its stamp if that
    is earlier: a stamp in the future, or on another clock, buys no extra time."""
    core = ready_core(command_timeout_s=0.5)
    now = 100.0
    core.set_agent(AgentCommand(0.2, 0.0, stamp), True, now)
    assert core.command_deadline() <= now + 0.5
    for t in (now, now + 0.2, now + 0.45):  # the link keeps returning the same command
        core.set_agent(AgentCommand(0.2, 0.0, stamp), True, t)
    assert core.wire_command(now + 0.5001) == (0, 0)
    assert "command_timeout" in core.stop_reasons(now + 0.5001)
    assert core.wire_command(now + 3600.0) == (0, 0)
    if stamp >= now:  # in the future: it drove for the whole timeout, no longer
        assert core.wire_command(now + 0.5) == (200, 0)
    elif stamp < now - 0.5:  # older than the timeout when it came: never drove
        assert core.wire_command(now) == (0, 0)


def test_queueing_in_the_link_still_counts_against_the_watchdog():
    core = ready_core(command_timeout_s=0.5)
    core.set_agent(AgentCommand(0.2, 0.0, 99.8), True, 100.0)  # received 0.2 s before we saw it
    assert core.command_deadline() == pytest.approx(100.3)
    assert core.wire_command(100.29) == (200, 0)
    assert core.wire_command(100.31) == (0, 0)


def test_a_failed_control_loop_holds_the_robot_until_a_fresh_command():
    core = ready_core()
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.0)
    core.drain_events()
    core.set_control(False, "RuntimeError: boom", 1.1)
    assert core.wire_command(1.1) == (0, 0)
    assert core.stop_reasons(1.1) == ("control",)
    assert ("control_failure", "RuntimeError: boom") in core.drain_events()
    core.set_control(True, "", 1.2)
    core.set_agent(AgentCommand(0.2, 0.0, 1.0), True, 1.2)  # the old command: not enough
    assert core.stop_reasons(1.2) == ("awaiting_fresh_command",)
    core.set_agent(AgentCommand(0.2, 0.0, 1.25), True, 1.25)
    assert core.wire_command(1.25) == (200, 0)


def test_poses_name_the_command_the_base_drives_under():
    """cmd_seq of a pose is the agent's sequence number of the command sent last, and HELD_SEQ
    before any command and while a stop reason holds the robot (the agent then skips the
    estimator's sample instead of pairing the twist with a command it does not answer)."""
    from bridge.core import HELD_SEQ

    core = ready_core()
    assert core.pose(0.0).cmd_seq == HELD_SEQ
    core.set_agent(AgentCommand(0.2, 0.0, 0.05, 41), True, 0.05)
    core.wire_command(0.05)
    assert core.pose(0.06).cmd_seq == 41
    core.set_agent(AgentCommand(0.1, 0.0, 0.10, 42), True, 0.10)
    assert core.pose(0.10).cmd_seq == 41  # not sent yet: the base still drives under 41
    core.wire_command(0.10)
    assert core.pose(0.11).cmd_seq == 42
    core.set_agent(AgentCommand(0.1, 0.0, 0.10, 42), False, 0.2)  # the agent is gone: held
    assert core.wire_command(0.2) == (0, 0)
    assert core.pose(0.21).cmd_seq == HELD_SEQ
