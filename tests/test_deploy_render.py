"""deploy: inventory validation, certificates, rendered bundles, Zenoh configs, push/status/stop."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

from deploy.certs import describe, ensure_certs
from deploy.cli import main as deploy_main
from deploy.inventory import InventoryError, load_inventory, parse_inventory
from deploy.remote import DryRun, parse_show, push, status, stop
from deploy.render import render
from deploy.zenohcfg import acl_policy

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "deploy" / "examples" / "inventory.toml"

BASE = {
    "fleet": "lab",
    "scenario": "turtlebot-2",
    "robots": [
        {"id": 1, "host": "tb@tb1.lab", "address": "10.0.0.1", "interface": "wlan0",
         "backend": "kobuki"},
        {"id": 2, "host": "tb@tb2.lab", "address": "10.0.0.2", "interface": "wlan0",
         "backend": "ros2"},
    ],
}


def _inv(**changes):
    data = copy.deepcopy(BASE)
    data.update(changes)
    return data


def _robot(i, **changes):
    data = copy.deepcopy(BASE)
    data["robots"][i].update(changes)
    return data


# ------------------------------------------------------------------------------------------
# Inventory
# ------------------------------------------------------------------------------------------


def test_example_inventory_loads():
    inv = load_inventory(EXAMPLE)
    assert inv.fleet == "lab" and inv.ids == (1, 2, 3, 4, 5)
    assert inv.zenoh.security == "mtls" and inv.zenoh.multicast
    assert inv.robot(5).backend == "ros2" and inv.robot(4).interface == "wlp2s0"


@pytest.mark.parametrize("data, message", [
    (_robot(1, id=1), "robots[1].id: 1 is used twice (robots[0] and robots[1])"),
    (_robot(1, host="other@TB1.lab"), "robots[1].host: 'tb1.lab' is used twice"),
    (_robot(1, address="10.0.0.1"), "robots[1].address: '10.0.0.1' is used twice"),
    (_robot(0, backend="roomba"), "robots[0].backend: must be one of kobuki, ros2, got 'roomba'"),
    (_robot(0, address="10.0.0.300"), "robots[0].address: '10.0.0.300' is not an IP address"),
    (_robot(0, address="bad host"), "robots[0].address: 'bad host' is not an IP address"),
    (_robot(0, host="-oProxyCommand=x"), "robots[0].host"),
    (_robot(0, interface="wlan0; rm -rf /"), "robots[0].interface"),
    (_robot(1, device="/dev/ttyUSB0"), "robots[1].device: only the kobuki backend"),
    (_robot(0, pose=[1, 2]), "robots[0].pose: must be [x, y, theta]"),
    (_robot(0, radius=-0.1), "robots[0].radius: must be >= 0"),
    (_robot(0, colour="red"), "robots[0].colour: unknown key"),
    (_robot(0, id=-3), "robots[0].id: must be in [0, 2147483647]"),
    (_robot(0, agent={"estimator": "hnn", "speed": 3}), "robots[0].agent.speed: unknown key"),
    (_robot(0, bridge={"watchdog_s": 30.0}), "robots[0].bridge.watchdog_s: must be <= 5 s"),
    (_inv(fleet="lab/1"), "fleet: 'lab/1' is not a valid name"),
    (_inv(robots=[]), "robots: must be a non-empty array"),
    (_inv(zenoh={"port": 70000}), "zenoh.port: must be in [1, 65535]"),
    (_inv(zenoh={"port": 7447, "bridge_port": 7447}), "zenoh.bridge_port: must differ"),
    (_inv(zenoh={"security": "tls"}), "zenoh.security: must be one of mtls, none, got 'tls'"),
    (_inv(zenoh={"multicast_address": "10.0.0.1:7446"}), "zenoh.multicast_address"),
    (_inv(zenoh={"mode": "client"}), "zenoh.mode: client mode needs at least one [[routers]]"),
    (_inv(routers=[{"name": "a", "host": "srv", "address": "10.0.0.1", "port": 7447}]),
     "routers[0].address: 10.0.0.1:7447 is also the endpoint of robots[0]"),
    (_inv(routers=[{"name": "a", "host": "s1"}, {"name": "a", "host": "s2"}]),
     "routers[1].name: 'a' is used twice"),
    (_inv(install={"config_dir": "etc/swarm"}), "install.config_dir: must be an absolute path"),
    (_inv(scenario="nope/missing.toml"), "scenario: file not found"),
    (_inv(scenario={"workspace": {"polygon": [[0, 0], [1, 0], [1, 1]]}}), "scenario.params: missing"),
    (_inv(scenario=3), "scenario: must be a scenario name or path, or a table"),
    ({k: v for k, v in BASE.items() if k != "scenario"}, "scenario: missing"),
    (_inv(extra=1), "extra: unknown key"),
])
def test_bad_inventories_name_the_key(data, message, tmp_path):
    with pytest.raises(InventoryError) as err:
        parse_inventory(data, tmp_path)
    assert message in str(err.value)


def test_load_errors_name_the_file(tmp_path):
    p = tmp_path / "inv.toml"
    p.write_text("fleet = \n")
    with pytest.raises(InventoryError, match="inv.toml: invalid TOML"):
        load_inventory(p)
    with pytest.raises(InventoryError, match="no such inventory file"):
        load_inventory(tmp_path / "absent.toml")


def test_render_rejects_what_the_scenario_rejects(tmp_path):
    # robot 3 has no pose hint and the bundled scenario has no robot 3
    data = copy.deepcopy(BASE)
    data["robots"].append({"id": 3, "host": "tb3", "address": "10.0.0.3", "interface": "wlan0",
                           "backend": "kobuki"})
    with pytest.raises(InventoryError, match=r"robots\[2\].pose: required"):
        render(parse_inventory(data, tmp_path), tmp_path / "out", tmp_path / "certs")
    # a pose outside the workspace is refused by the scenario's own validation
    bad = _robot(0, pose=[5.0, 5.0, 0.0])
    with pytest.raises(InventoryError, match="scenario: robots"):
        render(parse_inventory(bad, tmp_path), tmp_path / "out", tmp_path / "certs")
    # an agent setting the agent itself rejects
    worse = _robot(0, agent={"estimator": "magic"})
    with pytest.raises(InventoryError, match="robot 1: agent config: estimator"):
        render(parse_inventory(worse, tmp_path), tmp_path / "out", tmp_path / "certs")


# ------------------------------------------------------------------------------------------
# Rendering
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("example")
    inv = load_inventory(EXAMPLE)
    res = render(inv, tmp / "bundles", tmp / "certs")
    return inv, res, tmp


def test_example_renders_every_bundle(example):
    inv, res, tmp = example
    assert [b.name for b in res.bundles] == ["1", "2", "3", "4", "5"]
    assert res.seconds < 10
    for b in res.bundles:
        listing = {str(p.relative_to(b.path)) for p in b.path.rglob("*") if p.is_file()}
        assert listing == set(b.files)
        assert {"agent.toml", "bridge.toml", "zenoh-agent.json5", "zenoh-bridge.json5",
                "scenario.toml", "tls/ca.crt", "tls/robot.crt", "tls/robot.key",
                "systemd/swarm-agent.service", "systemd/swarm-bridge.service", "install.sh",
                "bundle.json"} <= listing
        assert ("udev/60-kobuki.rules" in listing) == (inv.robot(int(b.name)).backend == "kobuki")
        assert (b.path / "tls" / "robot.key").stat().st_mode & 0o077 == 0
        assert not (b.path / "tls" / "ca.key").exists()     # the CA key never leaves the folder
    assert (tmp / "certs" / ".gitignore").read_text().strip().endswith("*")


def test_every_rendered_zenoh_config_loads(example):
    import zenoh

    _, res, _ = example
    n = 0
    for b in res.bundles:
        for f in b.files:
            if f.endswith(".json5"):
                zenoh.Config.from_file(str(b.path / f))
                n += 1
    assert n == 10


def test_agent_config_is_what_swarm_agent_reads(example):
    from swarm.config import load_agent_config
    from swarm.mission.scenario import load_scenario

    inv, res, _ = example
    b = res.bundles[3]                              # robot 4, with an agent override
    cfg = load_agent_config(b.path / "agent.toml")
    assert cfg.fleet == "lab" and cfg.robot == 4 and cfg.estimator == "wls"
    assert cfg.zenoh.config_file == str(b.path / "zenoh-agent.json5")
    assert cfg.neighbour_timeout_s == 1.0 and cfg.pose_timeout_s == 0.5
    sc = load_scenario(cfg.scenario_ref())
    assert [r.id for r in sc.robots] == [1, 2, 3, 4, 5]
    assert sc.sensing.preset == "kobuki"  # the robots' drive model, for wls's lag fit
    assert sc.robots[3].radius == 0.15 and sc.robots[3].pose == (1.5, 0.5, 1.5708)
    assert sc.polygon[2] == (4.0, 3.0) and sc.params.v_max == 0.3


def test_bridge_config(example):
    _, res, _ = example
    k = tomllib.loads((res.bundles[0].path / "bridge.toml").read_text())
    assert k["fleet"] == "lab" and k["robot"] == 1
    assert k["zenoh"] == {"config_file": "zenoh-bridge.json5"}
    # r0: the robot's uncertainty radius r_i from the inventory reaches the bridge's radius floor.
    # r_max: the radius is capped, so that it stays within the peers' bound (the agents' r_max).
    assert k["kobuki"] == {"device": "/dev/kobuki", "command_timeout_s": 0.5,
                           "initial_pose": [0.5, 0.5, 0.0], "r0": 0.1, "r_max": 1.0}
    agent = tomllib.loads((res.bundles[0].path / "agent.toml").read_text())
    assert agent["r_max"] == 1.0
    r = tomllib.loads((res.bundles[4].path / "bridge.toml").read_text())
    assert r["ros2"]["namespace"] == "tb5" and r["ros2"]["command_timeout_s"] == 0.5
    from bridge.acceleration_limiter import LimiterConfig
    from bridge.config import BridgeConfig, apply_settings
    from bridge.core import CoreConfig

    cfg = apply_settings(BridgeConfig(core=CoreConfig(limiter=LimiterConfig())), k["kobuki"])
    assert cfg.device == "/dev/kobuki" and cfg.core.command_timeout_s == 0.5


def test_the_agents_radius_bound_is_the_fleets_largest_bridge_cap(tmp_path):
    data = tomllib.loads((ROOT / "deploy/examples/inventory.toml").read_text())
    data["robots"][2].setdefault("bridge", {})["extra"] = {"r_max": 2.5}
    res = render(parse_inventory(data, ROOT / "deploy/examples"), tmp_path / "out",
                 tmp_path / "certs")
    caps = [tomllib.loads((b.path / "bridge.toml").read_text()) for b in res.bundles]
    assert sorted({c[next(k for k in ("kobuki", "ros2") if k in c)]["r_max"] for c in caps}) \
        == [1.0, 2.5]
    for b in res.bundles:
        assert tomllib.loads((b.path / "agent.toml").read_text())["r_max"] == 2.5


def test_the_kobuki_only_settings_reach_the_bridge_from_the_inventory(tmp_path):
    from bridge.config import load_config
    from bridge.kobuki.settings import KobukiSettings

    extra = {"heading": "encoders", "firmware_major": -1}
    res = render(parse_inventory(_robot(0, bridge={"extra": extra}), tmp_path), tmp_path / "out",
                 tmp_path / "certs")
    assert tomllib.loads((res.bundles[0].path / "bridge.toml").read_text())["kobuki"]["heading"] == "encoders"
    cfg = load_config(res.bundles[0].path / "bridge.toml")
    assert cfg.kobuki == KobukiSettings(heading="encoders", firmware_major=None)
    bad = _robot(0, bridge={"extra": {"heading": "compass"}})
    with pytest.raises(InventoryError, match="robot 1: bridge config: heading: must be one of gyro, encoders"):
        render(parse_inventory(bad, tmp_path), tmp_path / "out2", tmp_path / "certs")


def _json5(path: Path) -> dict:
    text = path.read_text()
    return json.loads(text[text.index("{"):])


def test_peer_config_is_secure_and_meshed(example):
    inv, res, _ = example
    cfg = _json5(res.bundles[0].path / "zenoh-agent.json5")
    assert cfg["mode"] == "peer"
    assert cfg["listen"]["endpoints"] == ["tls/192.168.50.101:7447"]
    assert cfg["connect"]["endpoints"] == [
        "tls/192.168.50.102:7447", "tls/192.168.50.103:7447", "tls/192.168.50.104:7447",
        "tls/192.168.50.105:7447", "tls/192.168.50.101:7448"]
    assert cfg["scouting"]["multicast"]["enabled"] is True
    assert cfg["scouting"]["multicast"]["interface"] == "wlan0"
    link = cfg["transport"]["link"]
    assert link["protocols"] == ["tls"] and link["tx"]["lease"] == 2000
    tls = link["tls"]
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["root_ca_certificate"] == "/etc/swarm/tls/ca.crt"
    assert tls["connect_certificate"] == tls["listen_certificate"] == "/etc/swarm/tls/robot.crt"
    acl = cfg["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    bridge = _json5(res.bundles[3].path / "zenoh-bridge.json5")
    assert bridge["listen"]["endpoints"] == ["tls/192.168.50.104:7448"]
    assert bridge["connect"]["endpoints"] == ["tls/192.168.50.104:7447"]
    assert bridge["scouting"]["multicast"]["interface"] == "wlp2s0"


def test_acl_gives_each_robot_only_its_own_keys():
    inv = parse_inventory(_inv(routers=[{"name": "hq", "host": "srv", "address": "10.0.9.9"}]))
    acl = acl_policy(inv)
    rules = {r["id"]: r for r in acl["rules"]}
    pol = {p["id"]: p for p in acl["policies"]}
    subj = {s["id"]: s for s in acl["subjects"]}
    for rid in (1, 2):
        assert subj[f"robot-{rid}"]["cert_common_names"] == [str(rid)]
        own = rules[f"own-{rid}"]
        assert own["key_exprs"] == [f"swarm/lab/{rid}/**"] and own["flows"] == ["ingress"]
        assert set(own["messages"]) >= {"put", "delete", "liveliness_token"}
        assert pol[f"robot-{rid}"]["rules"] == ["fleet-read", "fleet-send", f"own-{rid}"]
    read = rules["fleet-read"]
    assert read["key_exprs"] == ["swarm/lab/**"]
    assert {"declare_subscriber", "declare_liveliness_subscriber"} <= set(read["messages"])
    assert "put" not in read["messages"]
    assert rules["fleet-send"]["flows"] == ["egress"]
    assert pol["operator"]["rules"] == ["fleet-read", "fleet-send"]     # never writes
    assert subj["routers"]["cert_common_names"] == ["router-hq"]
    assert rules["routed"]["key_exprs"] == ["swarm/lab/**"]
    # no rule grants anything outside the fleet's keys
    assert all(k.startswith("swarm/lab/") for r in acl["rules"] for k in r["key_exprs"])


def test_certificates_carry_the_robot_identity(example):
    from cryptography import x509

    inv, res, tmp = example
    ca = x509.load_pem_x509_certificate((tmp / "certs" / "ca.crt").read_bytes())
    for r in inv.robots:
        cert = x509.load_pem_x509_certificate(
            (res.bundles[r.id - 1].path / "tls" / "robot.crt").read_bytes())
        cert.verify_directly_issued_by(ca)
        cn, dns, ips = describe(cert)
        assert cn == str(r.id)
        assert dns == (r.hostname,) and ips == (r.address,)
    # a second run keeps every valid certificate (adding a robot does not re-key the fleet)
    again = ensure_certs(inv, tmp / "certs")
    assert again.issued == [] and "ca" in again.kept


def test_certificates_are_reissued_when_the_names_change(tmp_path):
    inv = parse_inventory(BASE, tmp_path)
    first = ensure_certs(inv, tmp_path / "c")
    assert set(first.issued) == {"ca", "robot-1", "robot-2", "operator"}
    moved = parse_inventory(_robot(0, address="10.0.0.9"), tmp_path)
    second = ensure_certs(moved, tmp_path / "c")
    assert second.issued == ["robot-1"]


def test_units_and_install_script(example):
    inv, res, _ = example
    agent = (res.bundles[0].path / "systemd" / "swarm-agent.service").read_text()
    assert "ExecStart=/opt/swarm/venv/bin/swarm agent --id 1 --config /etc/swarm/agent.toml" in agent
    assert "After=network-online.target swarm-bridge.service" in agent
    assert "Restart=on-failure" in agent and "User=turtlebot" in agent
    bridge = (res.bundles[0].path / "systemd" / "swarm-bridge.service").read_text()
    assert ("ExecStart=/opt/swarm/venv/bin/swarm-bridge kobuki --robot 1 --device /dev/kobuki "
            "--config /etc/swarm/bridge.toml") in bridge
    assert "ExecStopPost=-/opt/swarm/venv/bin/deploy kobuki-stop --device /dev/kobuki" in bridge
    assert "BindsTo=dev-kobuki.device" in bridge
    ros = (res.bundles[4].path / "systemd" / "swarm-bridge.service").read_text()
    assert "swarm-bridge ros2 --robot 5 --config /etc/swarm/bridge.toml" in ros
    assert "BindsTo" not in ros and "udev" not in (res.bundles[4].path / "install.sh").read_text()
    rule = (res.bundles[0].path / "udev" / "60-kobuki.rules").read_text()
    assert 'SYMLINK+="kobuki"' in rule and 'ATTR{device/latency_timer}="1"' in rule
    assert 'ATTRS{idVendor}=="0403"' in rule and 'ATTRS{idProduct}=="6001"' in rule
    script = res.bundles[0].path / "install.sh"
    assert subprocess.run(["sh", "-n", str(script)]).returncode == 0
    text = script.read_text()
    assert "systemctl enable swarm-bridge.service swarm-agent.service" in text
    assert 'install -m 0640 -o root -g "$GROUP" "tls/$f"' in text


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_units_pass_systemd_analyze(tmp_path):
    """The units verify with systemd's own checker (binaries pointed at this environment's: an
    install of the package made before the console script's rename has ``bridge``, not
    ``swarm-bridge``)."""
    env_bin, bin_dir = Path(sys.executable).parent, tmp_path / "bin"
    bin_dir.mkdir()
    for name, fallback in (("swarm", "swarm"), ("deploy", "deploy"), ("swarm-bridge", "bridge")):
        target = env_bin / name if (env_bin / name).exists() else env_bin / fallback
        (bin_dir / name).symlink_to(target)
    data = _inv(install={"bin_dir": str(bin_dir), "user": "root", "config_dir": str(tmp_path)})
    data["robots"][0]["device"] = "/dev/null"
    res = render(parse_inventory(data, tmp_path), tmp_path / "out", tmp_path / "certs")
    units = [str(b.path / "systemd" / u) for b in res.bundles
             for u in ("swarm-agent.service", "swarm-bridge.service")]
    r = subprocess.run(["systemd-analyze", "verify", *units], capture_output=True, text=True,
                       timeout=60)
    problems = [line for line in (r.stdout + r.stderr).splitlines()
                if "swarm-" in line and "dev-null.device" not in line]
    assert not problems, problems


def test_embedded_scenario_and_in_place_paths(tmp_path):
    data = _inv(scenario={
        "workspace": {"polygon": [[0, 0], [3, 0], [3, 3], [0, 3]]},
        "params": {"k_w": 0.2, "kp": 1.0, "r_robot": 0.11, "l": 0.1, "alpha": 3000.0, "beta": 1.0},
    })
    data["robots"][0]["pose"] = [0.5, 0.5, 0.0]
    data["robots"][1]["pose"] = [2.5, 2.5, 0.0]
    inv = parse_inventory(data, tmp_path)
    res = render(inv, tmp_path / "out", tmp_path / "certs", in_place=True)
    b = res.bundles[0]
    cfg = _json5(b.path / "zenoh-agent.json5")
    assert cfg["transport"]["link"]["tls"]["root_ca_certificate"] == str(b.path / "tls" / "ca.crt")
    scen = tomllib.loads((b.path / "scenario.toml").read_text())
    assert scen["robots"] == [{"id": 1, "pose": [0.5, 0.5, 0.0], "gain": [1.0, 1.0], "radius": 0.1},
                              {"id": 2, "pose": [2.5, 2.5, 0.0], "gain": [1.0, 1.0], "radius": 0.1}]
    assert "ExecStart" in (b.path / "systemd" / "swarm-agent.service").read_text()
    assert f"WorkingDirectory={b.path}" in (b.path / "systemd" / "swarm-agent.service").read_text()
    # rendering again replaces the bundles; a folder that is not a bundle is never removed
    render(inv, tmp_path / "out", tmp_path / "certs", in_place=True)
    (tmp_path / "out" / "robot-2" / "bundle.json").unlink()
    with pytest.raises(InventoryError, match="not a rendered bundle"):
        render(inv, tmp_path / "out", tmp_path / "certs")


def test_insecure_mode_has_no_tls_and_says_so(tmp_path, capsys):
    p = tmp_path / "inv.toml"
    p.write_text(tomli_w.dumps(_inv(zenoh={"security": "none", "multicast": False})))
    assert deploy_main(["render", str(p), "--out", str(tmp_path / "out")]) == 0
    assert "WARNING" in capsys.readouterr().out
    cfg = _json5(tmp_path / "out" / "robot-1" / "zenoh-agent.json5")
    assert cfg["listen"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert "access_control" not in cfg and "tls" not in cfg["transport"]["link"]
    assert not (tmp_path / "out" / "robot-1" / "tls").exists()


def test_router_bundle_and_client_mode(tmp_path):
    import zenoh

    data = _inv(zenoh={"mode": "client"},
                routers=[{"name": "hq", "host": "admin@srv.lab", "address": "10.0.9.9"},
                         {"name": "site-b", "host": "srv2.lab", "address": "10.1.9.9",
                          "port": 7450}])
    res = render(parse_inventory(data, tmp_path), tmp_path / "out", tmp_path / "certs")
    names = [b.path.name for b in res.bundles]
    assert names == ["robot-1", "robot-2", "router-hq", "router-site-b"]
    r = _json5(tmp_path / "out" / "router-hq" / "router.json5")
    zenoh.Config.from_file(str(tmp_path / "out" / "router-hq" / "router.json5"))
    assert r["mode"] == "router" and r["listen"]["endpoints"] == ["tls/10.0.9.9:7447"]
    assert r["connect"]["endpoints"] == ["tls/10.1.9.9:7450"]
    assert r["transport"]["link"]["tls"]["listen_certificate"] == "/etc/swarm/tls/router.crt"
    unit = (tmp_path / "out" / "router-hq" / "systemd" / "swarm-router.service").read_text()
    assert "deploy router --config /etc/swarm/router.json5" in unit
    robot = _json5(tmp_path / "out" / "robot-1" / "zenoh-agent.json5")
    assert robot["mode"] == "client" and robot["listen"]["endpoints"] == []
    assert robot["connect"]["endpoints"] == ["tls/10.0.9.9:7447", "tls/10.1.9.9:7450"]
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(
        (tmp_path / "out" / "router-hq" / "tls" / "router.crt").read_bytes())
    assert describe(cert) == ("router-hq", ("srv.lab",), ("10.0.9.9",))


# ------------------------------------------------------------------------------------------
# push, status, stop
# ------------------------------------------------------------------------------------------


def test_push_dry_run_prints_every_command(example, capsys):
    inv, res, tmp = example
    runner = DryRun()
    results = push(inv, tmp / "bundles", runner, start=True)
    assert all(r.ok for r in results) and len(runner.commands) == 15
    first = runner.commands[:3]
    assert first[0][:1] == ["ssh"] and first[0][-2:] == [
        "turtlebot@tb1.lab", "mkdir -p .swarm-bundle/robot-1 && chmod 700 .swarm-bundle/robot-1"]
    assert first[1][0] == "rsync" and first[1][-2:] == [
        str(tmp / "bundles" / "robot-1") + "/", "turtlebot@tb1.lab:.swarm-bundle/robot-1/"]
    assert first[2][-1] == 'sudo -n sh "$HOME"/.swarm-bundle/robot-1/install.sh --start'
    assert "BatchMode=yes" in first[0]
    out = capsys.readouterr().out
    assert out.count("\n") == 15 and "ubuntu@tb5.lab" in out
    with pytest.raises(FileNotFoundError, match="run deploy render first"):
        push(inv, tmp / "nowhere", DryRun())


def test_stop_reaches_every_robot_bridge_first(example):
    inv, _, _ = example
    runner = DryRun()
    results = stop(inv, runner)
    assert [r.target.name for r in results] == ["1", "2", "3", "4", "5"]
    cmd = runner.commands[0][-1]
    assert cmd.index("stop swarm-bridge.service") < cmd.index("stop swarm-agent.service")
    assert "; " in cmd      # the agent is stopped even when stopping the bridge failed
    runner = DryRun()
    stop(inv, runner, robots=[2], disable=True)
    assert len(runner.commands) == 1 and "disable --now swarm-bridge.service" in runner.commands[0][-1]
    with pytest.raises(ValueError, match="no robot 9"):
        stop(inv, DryRun(), robots=[9])


class FakeRunner(DryRun):
    """Answers like ssh would: robot 2 unreachable, the others with systemctl output."""

    def run(self, argv):
        self.commands.append(argv)
        host = argv[-2]
        if "tb2" in host:
            return 255, "ssh: connect to host tb2.lab port 22: No route to host"
        if "systemctl show" in argv[-1]:
            return 0, ("Id=swarm-bridge.service\nActiveState=active\nSubState=running\nNRestarts=0\n\n"
                       "Id=swarm-agent.service\nActiveState=failed\nSubState=failed\nNRestarts=5\n")
        return 0, ""

    dry = False


def test_status_and_stop_report_each_robot(example):
    inv, _, _ = example
    results = status(inv, FakeRunner())
    by = {r.target.name: r for r in results}
    assert not by["2"].ok and "No route to host" in by["2"].output
    assert not by["1"].ok and "swarm-agent: failed/failed (restarts 5)" in by["1"].output
    assert "swarm-bridge: active/running" in by["1"].output
    results = stop(inv, FakeRunner())
    assert [r.ok for r in results] == [True, False, True, True, True]
    assert "NOT STOPPED" in results[1].output
    assert parse_show("Id=a\nX=1\n\nId=b\nX=2") == {"a": {"Id": "a", "X": "1"},
                                                    "b": {"Id": "b", "X": "2"}}


def test_cli(tmp_path, capsys):
    assert deploy_main(["check", str(EXAMPLE)]) == 0
    assert "fleet lab: 5 robots" in capsys.readouterr().out
    out = tmp_path / "b"
    assert deploy_main(["render", str(EXAMPLE), "--out", str(out), "--certs",
                        str(tmp_path / "c")]) == 0
    assert "rendered 5 bundles" in capsys.readouterr().out
    assert deploy_main(["certs", str(EXAMPLE), "--out", str(tmp_path / "c")]) == 0
    assert "issued nothing" in capsys.readouterr().out
    assert deploy_main(["push", str(EXAMPLE), "--bundles", str(out), "--dry-run",
                        "--robots", "3"]) == 0
    assert capsys.readouterr().out.count("tb3.lab") == 3
    assert deploy_main(["stop", str(EXAMPLE), "--dry-run"]) == 0
    assert capsys.readouterr().out.count("systemctl stop swarm-bridge.service") == 5
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(_robot(1, id=1)))
    assert deploy_main(["check", str(bad)]) == 2
    assert "robots[1].id: 1 is used twice" in capsys.readouterr().err


def test_kobuki_stop_writes_a_zero_command(tmp_path):
    from deploy.services import _kobuki_stop_frame, kobuki_stop

    frame = _kobuki_stop_frame()
    assert frame == bytes.fromhex("aa55060104000000000" + "3")
    dev = tmp_path / "fake-kobuki"
    dev.write_bytes(b"")
    assert kobuki_stop(str(dev), repeat=2) == 0
    assert dev.read_bytes() == frame * 2


def test_rendered_toml_round_trips_under_its_header():
    from deploy.render import _toml

    data = {"a": 1, "b": 0.1, "c": "x\"y\\z", "d": [[1.0, 2.0], [3.0, 4.5]], "e": True,
            "t": {"k": "v", "sub": {"z": -1}}, "rows": [{"id": 1}, {"id": 2, "p": [0.1, 0.2]}],
            "inline": [{"x": 1}], "key with space": 2}
    text = _toml(data, header="h\nline 2 from /tmp/in\x01v\x7f.toml")
    assert text.startswith("# h\n# line 2 from /tmp/in\\x01v\\x7f.toml\n")
    assert tomllib.loads(text) == data


# ------------------------------------------------------------------------------------------
# Maps travel with the bundle (issue 16, item 6)
# ------------------------------------------------------------------------------------------


def _lab_map_obstacle_area():
    from swarm.geometry import Workspace
    from swarm.mission.occupancy import load_map
    from swarm.mission.scenario import resolve_scenario

    m = load_map(resolve_scenario("lab-map").parent / "maps" / "lab.yaml")
    return Workspace(m.extent(), m.obstacles()).free_polygon.area


def test_a_scenarios_map_is_copied_into_the_bundle_and_loads_from_it(tmp_path):
    from swarm.config import load_agent_config
    from swarm.runtime import build_agent

    data = _inv(scenario="lab-map", zenoh={"security": "none"})
    res = render(parse_inventory(data, tmp_path), tmp_path / "out")
    b = res.bundles[0]
    assert {"maps/lab.yaml", "maps/lab.pgm"} <= set(json.loads(
        (b.path / "bundle.json").read_text())["files"])
    scen = tomllib.loads((b.path / "scenario.toml").read_text())
    assert scen["workspace"] == {"map": "maps/lab.yaml"}
    assert "install -D -m 0644" in (b.path / "install.sh").read_text()  # makes maps/
    # the bundle moved elsewhere (as install.sh copies it): its paths are its own
    moved = tmp_path / "elsewhere"
    shutil.copytree(b.path, moved)
    shutil.rmtree(tmp_path / "out")
    agent, sc = build_agent(load_agent_config(moved / "agent.toml"))
    assert sc.map is not None and sc.map.source == str(moved / "maps" / "lab.yaml")
    assert agent.ws.has_obstacles
    assert agent.ws.free_polygon.area == pytest.approx(_lab_map_obstacle_area())


def test_an_agent_tables_map_travels_and_a_broken_one_names_its_key(tmp_path):
    from swarm.config import load_agent_config
    from swarm.mission.scenario import resolve_scenario
    from swarm.runtime import build_agent

    room = tmp_path / "room"
    room.mkdir()
    src = resolve_scenario("lab-map").parent / "maps"
    (room / "lab.yaml").write_text((src / "lab.yaml").read_text().replace(
        "image: lab.pgm", "image: ../images/lab.pgm"))
    (tmp_path / "images").mkdir()
    shutil.copyfile(src / "lab.pgm", tmp_path / "images" / "lab.pgm")
    data = _inv(zenoh={"security": "none"},
                agent={"workspace": {"map": "room/lab.yaml", "cells": "clipped"}})
    res = render(parse_inventory(data, tmp_path), tmp_path / "out")
    for b in res.bundles:
        agent_toml = tomllib.loads((b.path / "agent.toml").read_text())
        assert agent_toml["workspace"] == {"map": "maps/lab.yaml", "cells": "clipped"}
        assert "image: lab.pgm" in (b.path / "maps" / "lab.yaml").read_text()
        agent, sc = build_agent(load_agent_config(b.path / "agent.toml"))
        assert sc.cells == "clipped" and agent.ws.has_obstacles
        assert agent.ws.free_polygon.area == pytest.approx(_lab_map_obstacle_area())
    (tmp_path / "images" / "lab.pgm").unlink()
    with pytest.raises(InventoryError, match=r"agent\.workspace\.map: .*lab\.yaml: image: "
                                             r"image file not found"):
        render(parse_inventory(data, tmp_path), tmp_path / "out")
    bad = _inv(zenoh={"security": "none"}, agent={"workspace": {"map": ""}})
    with pytest.raises(InventoryError, match=r"agent\.workspace\.map"):
        parse_inventory(bad, tmp_path)
