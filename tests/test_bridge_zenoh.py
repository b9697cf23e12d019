"""The bridge's Zenoh link on loopback (a raw peer session plays the agent and the monitors),
and the bridge config file as ``deploy render`` writes it."""

import math
import time
from pathlib import Path

import pytest

from bridge.config import load_config, load_identity, load_ros2_config
from bridge.zenoh_link import LinkUnavailable, ZenohLink, open_link
from swarm import keys, wire
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports

FLEET = "zl"


def _wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def pair():
    """An open ZenohLink of robot 3 and a peer Bus connected to it."""
    port_link, port_peer = free_ports(2)
    link = ZenohLink(FLEET, 3, ZenohSettings(listen=tuple(endpoints([port_link])), lease_ms=1000),
                     status_hz=10.0).open()
    peer = Bus.open(ZenohSettings(listen=tuple(endpoints([port_peer])),
                                  connect=tuple(endpoints([port_link])), lease_ms=1000))
    try:
        yield link, peer
    finally:
        peer.close()
        link.close()


def _cmd(seq, v, omega, rid=3, epoch=11):
    return wire.encode(wire.Cmd(wire.Header(rid, epoch, seq, time.time()), v, omega))


def test_commands_are_validated_sequenced_and_wake_the_loop(pair):
    link, peer = pair
    drives = Liveliness()
    peer.watch(keys.alive(FLEET, 3, "drive"), drives)
    assert _wait(lambda: drives.is_alive(keys.alive(FLEET, 3, "drive")), 5)
    pub = peer.publisher(keys.topic(FLEET, 3, "cmd"))
    assert link.latest_command() is None
    got = None
    for seq in range(200):  # the first samples may go before the subscription is matched
        pub.put(_cmd(seq, 0.2, -0.1))
        if link.wait_for_command(0.02):
            got = link.latest_command()
            if got is not None:
                break
    assert got is not None and (got.v, got.omega) == (0.2, -0.1)
    assert abs(got.received - time.monotonic()) < 1.0
    # wake-up latency: a command reaches wait_for_command within a few ms
    link.latest_command()
    t0 = time.monotonic()
    pub.put(_cmd(1000, 0.3, 0.0))
    assert link.wait_for_command(1.0)
    assert time.monotonic() - t0 < 0.05
    newest = link.latest_command()
    assert newest.v == 0.3 and newest.seq == 1000  # the agent's sequence number travels along
    # every rejection is counted by reason; the newest good command stays
    bad = [(b"\xc1garbage", "msgpack"), (_cmd(5, 0.9, 0.0), "replay"),
           (_cmd(2000, 0.9, 0.0, rid=4), "id_mismatch"),
           (wire.encode(wire.Pose(wire.Header(3, 11, 3000, 0.0), 0, 0, 0, 0, 0, 0, 0)), "kind")]
    for payload, _ in bad:
        pub.put(payload)
        assert link.wait_for_command(1.0)
        link.latest_command()
    assert _wait(lambda: (link.latest_command() or True) and link.rejections.total >= 4, 2)
    assert {r: link.rejections.counts[r] for _, r in bad} == {r: 1 for _, r in bad}
    assert link.latest_command().v == 0.3
    # after the agent's token went, a new agent may start an older epoch (its clock set back)
    token = keys.alive(FLEET, 3, "agent")
    peer.token(token)
    assert _wait(link.agent_alive, 2)
    peer._declared.pop().undeclare()
    assert _wait(lambda: not link.agent_alive(), 2)
    pub.put(_cmd(0, -0.2, 0.0, epoch=1))
    assert _wait(lambda: link.latest_command().v == -0.2, 2)
    assert link.rejections.counts["replay"] == 1


def test_liveliness_fix_pose_event_and_status(pair):
    link, peer = pair
    poses, events, statuses = Inbox(), Inbox(), Inbox()
    peer.subscribe(keys.topic(FLEET, 3, "pose"), poses)
    peer.subscribe(keys.topic(FLEET, 3, "event"), events)
    peer.subscribe(keys.topic(FLEET, 3, "drive_status"), statuses)
    link.set_status_source(lambda: {"core_commands": 7, "radius": 0.05, "bad": math.nan})
    assert not link.agent_alive()
    peer.token(keys.alive(FLEET, 3, "agent"))
    assert link.wait_for_command(2.0) and _wait(link.agent_alive, 2)
    fixes = peer.publisher(keys.topic(FLEET, 3, "fix"))
    fix = None
    for seq in range(100):
        fixes.put(wire.encode(wire.Fix(wire.Header(3, 5, seq, time.time()), 1.0, 2.0, 0.5, 0.02)))
        time.sleep(0.01)
        fix = link.take_fix()
        if fix is not None:
            break
    assert fix == (1.0, 2.0, 0.5, 0.02) and link.take_fix() is None
    msgs = []
    for k in range(100):
        link.publish_pose(0.1 * k, 0.2, 0.3, 0.4, 0.5, 0.06, 123.0 + k, 1000)
        link.publish_event("bumper", "active: left" + "x" * 300)  # detail cut to 200 chars
        time.sleep(0.005)
        msgs += [wire.decode(p, "pose", 3) for _, p, _ in poses.take()]
        if msgs:
            break
    assert msgs and msgs[-1].radius == 0.06 and msgs[-1].y == 0.2 and msgs[-1].cmd_seq == 1000
    link.publish_event("stop", "agent_lost")
    assert _wait(lambda: any(wire.decode(p, "event", 3).event == "stop"
                             for _, p, _ in events.take()), 2)
    link.publish_pose(math.nan, 0, 0, 0, 0, 0, 0)  # not finite: counted, never sent
    assert link.counts["publish_errors"] == 1
    found = {}
    assert _wait(lambda: found.update({k: wire.decode(p, "status", 3)
                                       for k, p, _ in statuses.take()}) or found, 2)
    st = next(iter(found.values()))
    assert st.role == "drive" and st.values["core_commands"] == 7
    assert st.values["agent_alive"] == 1 and "bad" not in st.values
    assert st.values["link_fixes"] == 1 and len(st.values) <= 48


def test_open_link_reads_the_config_and_reports_bad_settings(tmp_path):
    class Args:
        robot = 2
        fleet = None
        config = None

    with pytest.raises(LinkUnavailable, match="fleet"):
        open_link(Args())
    p = tmp_path / "bridge.toml"
    p.write_text('fleet = "of"\nrobot = 9\n[zenoh]\nlease_ms = 5\n')
    Args.config = str(p)
    with pytest.raises(LinkUnavailable, match="zenoh.lease_ms"):
        open_link(Args())
    (port,) = free_ports(1)
    p.write_text(f'fleet = "of"\nrobot = 9\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    link = open_link(Args())
    try:
        assert isinstance(link, ZenohLink) and link.robot == 2 and link.fleet == "of"
    finally:
        link.close()


def test_bridge_file_as_deploy_renders_it(tmp_path):
    from tomli_w import dumps

    from deploy.inventory import load_inventory
    from deploy.render import bridge_data

    inv = load_inventory(Path(__file__).parent.parent / "deploy" / "examples" / "inventory.toml")
    kob = next(r for r in inv.robots if r.backend == "kobuki")
    ros = next(r for r in inv.robots if r.backend == "ros2")
    (tmp_path / "zenoh-bridge.json5").write_text("{}\n")
    pk, pr = tmp_path / "kobuki.toml", tmp_path / "ros2.toml"
    pk.write_text(dumps(bridge_data(inv, kob)))
    pr.write_text(dumps(bridge_data(inv, ros)))
    ident = load_identity(pk)
    assert (ident.fleet, ident.robot) == (inv.fleet, kob.id)
    assert ident.zenoh.config_file == str(tmp_path / "zenoh-bridge.json5")
    cfg = load_config(pk, {"device": None})
    assert cfg.device == kob.device and cfg.core.command_timeout_s == 0.5
    assert cfg.core.initial_pose == tuple(float(v) for v in kob.pose)
    rcfg = load_ros2_config(pr)
    assert rcfg.namespace == "tb5" and rcfg.command_topic == "commands/velocity"
    assert rcfg.core.initial_pose == tuple(float(v) for v in ros.pose)
    assert load_identity(pr, robot=8).robot == 8
    pr.write_text('fleet = "x"\n[ros2]\nodom_topic = ""\n')
    with pytest.raises(ValueError, match="odom_topic"):
        load_ros2_config(pr)
    pr.write_text('fleet = "x"\n[ros2]\nheading = "gyro"\n')
    with pytest.raises(ValueError, match="heading"):
        load_ros2_config(pr)
