"""Secure multi-host tests in network namespaces: rendered bundles, mTLS and the ACL at work.

Each "laptop" is a network namespace made by the test, wired to the others through a bridge in a
hub namespace, on a private 10.231.x.0/24 subnet (multicast scouting off, static endpoints only).
Hosts 1-3 are robots 1-3 of the fleet; host 4 holds a certificate of another CA with CN "1"
(impersonating robot 1); host 5 holds the valid fleet certificate of robot 4 and tries to
write robots 1-3's keys; host 6 is the operator (read-only certificate) watching the fleet.

Two tests: raw Zenoh sessions with the rendered configs (what mTLS + ACL let through, message by
message) and the real processes (``swarm agent`` with ``simworld serve`` as each laptop's drive),
which must discover each other, converge, and count nothing from the intruders. Every process is
ended by PID and every namespace removed, also on failure; a process left behind fails the test.
The namespace lab itself is ``tests/netns.py``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import pytest
import tomli_w
from netns import Lab, netns_usable

from deploy.certs import CertificateSubject, _write_cert, _write_key, issue, make_ca
from deploy.inventory import load_inventory
from deploy.render import render

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="network namespaces need Linux")

FLEET = "nstest"
PORT, BRIDGE_PORT = 17447, 17448


@pytest.fixture
def lab():
    reason = netns_usable()
    if reason:
        pytest.skip(f"network namespaces unavailable: {reason}")
    with Lab(6, prefix="swd", net="10.231") as lab_:
        yield lab_
        left = lab_.leftovers()
    assert not lab_.remaining(), lab_.remaining()
    assert not left, f"processes left running: {left}"


def _inventory(lab: Lab, folder: Path, router: bool = False) -> Path:
    """Robots 1-3 on hosts 1-3, robot 4 (whose certificate the intruder holds) on host 5."""
    robots = []
    for rid, host, pose in ((1, 1, [0.4, 0.5, 0.0]), (2, 2, [0.4, 1.5, 0.0]),
                            (3, 3, [1.6, 1.0, 3.1]), (4, 5, [1.0, 1.8, 0.0])):
        robots.append({"id": rid, "host": f"lab@laptop{host}.test", "address": lab.address(host),
                       "interface": lab.ifaces[host - 1], "backend": "kobuki", "pose": pose,
                       "radius": 0.1})
    inv = {"fleet": FLEET, "scenario": "turtlebot-2",
           "agent": {"status_hz": 4.0, "timeouts": {"neighbour_s": 1.0, "pose_s": 0.5}},
           "zenoh": {"port": PORT, "bridge_port": BRIDGE_PORT, "multicast": False,
                     "lease_ms": 1000, "open_timeout_ms": 2000},
           "robots": robots}
    if router:   # robots as clients of a router on host 6
        inv["zenoh"]["mode"] = "client"
        inv["routers"] = [{"name": "hq", "host": "admin@server.test", "address": lab.address(6),
                           "port": PORT}]
    path = folder / "inventory.toml"
    path.write_text(tomli_w.dumps(inv))
    return path


def _foreign_config(lab: Lab, bundles: Path, folder: Path) -> Path:
    """Robot 1's agent config on host 4 with a certificate of another CA claiming CN "1"."""
    ca_key, ca_cert = make_ca("not the fleet CA")
    key, cert = issue(ca_key, ca_cert, CertificateSubject("intruder", "1", (), (lab.address(4),)))
    tls = folder / "foreign"
    tls.mkdir()
    _write_cert(tls / "ca.crt", ca_cert)
    _write_cert(tls / "robot.crt", cert)
    _write_key(tls / "robot.key", key)
    text = (bundles / "robot-1" / "zenoh-agent.json5").read_text()
    cfg = json.loads(text[text.index("{"):])
    cfg["listen"]["endpoints"] = [f"tls/{lab.address(4)}:{PORT}"]
    cfg["connect"]["endpoints"] = [f"tls/{lab.address(k)}:{PORT}" for k in (1, 2, 3)]
    t = cfg["transport"]["link"]["tls"]
    for k in ("listen", "connect"):
        t[f"{k}_private_key"] = str(tls / "robot.key")
        t[f"{k}_certificate"] = str(tls / "robot.crt")
    t["root_ca_certificate"] = str(tls / "ca.crt")
    out = folder / "foreign.json5"
    out.write_text(json.dumps(cfg, indent=2))
    return out


def _operator_config(lab: Lab, inv_path: Path, certs: Path, folder: Path) -> Path:
    from deploy.zenohcfg import operator_config

    inv = load_inventory(inv_path)
    cfg = operator_config(inv, str(certs / "ca.crt"), str(certs / "operator.crt"),
                          str(certs / "operator.key"))
    out = folder / "operator.json5"
    out.write_text(json.dumps(cfg, indent=2))
    return out


# A small Zenoh program for the hosts: a legitimate robot, an intruder or a monitor. It ends
# by itself after its duration (or on SIGTERM) and writes what it saw as JSON.
PEER = textwrap.dedent('''
    import json, math, signal, sys, threading, time, zenoh
    from collections import Counter
    from swarm import keys, wire

    role, config, fleet, me, seconds, out = sys.argv[1:7]
    me, seconds = int(me), float(seconds)
    victims = [int(v) for v in sys.argv[7].split(",")] if role == "intruder" else []
    INTRUDER_EPOCH = 1  # intruders stamp epoch 1: anything carrying it came from them
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    zenoh.init_log_from_env_or("error")
    session = zenoh.open(zenoh.Config.from_file(config))
    seen, intruded, legit, lock = Counter(), Counter(), Counter(), threading.Lock()
    last_state, last_status, most_neighbours, alive, ever = {}, {}, {}, set(), set()

    def on_sample(s):
        key, data = str(s.key_expr), s.payload.to_bytes()
        with lock:
            seen[key] += 1
            parsed = keys.parse(key)
            try:
                msg = wire.decode(data, parsed[2] if parsed else None)
            except Exception:
                if data.startswith(b"legit"):
                    legit[key] += 1
                elif data.startswith(b"intruder"):
                    intruded[key] += 1
                return
            if msg.header.epoch == INTRUDER_EPOCH:
                intruded[key] += 1
            elif msg.KIND == "state":
                last_state[msg.header.id] = [list(msg.point), list(msg.target), msg.header.t]
            elif msg.KIND == "status":
                last_status[f"{msg.role}-{msg.header.id}"] = dict(msg.values)
                name = f"{msg.role}-{msg.header.id}"
                most_neighbours[name] = max(most_neighbours.get(name, 0),
                                            int(msg.values.get("neighbours", 0)))

    def on_alive(s):
        with lock:
            (alive.add if s.kind == zenoh.SampleKind.PUT else alive.discard)(str(s.key_expr))
            if s.kind == zenoh.SampleKind.PUT:
                ever.add(str(s.key_expr))

    subs = [session.declare_subscriber(f"swarm/{fleet}/**", on_sample),
            session.liveliness().declare_subscriber(f"swarm/{fleet}/**", on_alive, history=True)]
    tokens, peers = [], 0
    if role == "robot":
        tokens.append(session.liveliness().declare_token(keys.alive(fleet, me, "agent")))
    if role == "intruder":
        for v in victims:
            tokens.append(session.liveliness().declare_token(keys.alive(fleet, v, "drive")))
    pose, cmd, cmd_at = None, (0.0, 0.0), -1e9
    if role == "drive":  # a unicycle with gain 1 standing in for the bridge and the Kobuki
        pose = [float(x) for x in sys.argv[7].split(",")]
        drive_epoch = time.time_ns()
        tokens.append(session.liveliness().declare_token(keys.alive(fleet, me, "drive")))

        def on_cmd(s):
            global cmd, cmd_at
            try:
                m = wire.decode(s.payload.to_bytes(), "cmd", me)
            except wire.WireError:
                return
            cmd, cmd_at = (m.v, m.omega), time.monotonic()

        subs.append(session.declare_subscriber(keys.topic(fleet, me, "cmd"), on_cmd))
        pose_pub = session.declare_publisher(keys.topic(fleet, me, "pose"))
    seq, t0, last = 0, time.time(), time.monotonic()
    h = lambda rid: wire.Header(rid, INTRUDER_EPOCH, seq, time.time())
    period = 0.02 if role == "drive" else 0.05
    while not stop.wait(period) and time.time() - t0 < seconds:
        seq += 1
        peers = max(peers, len(list(session.info.peers_zid()))
                    + len(list(session.info.routers_zid())))
        if role == "robot":
            session.put(keys.topic(fleet, me, "state"), b"legit %d %d" % (me, seq))
        elif role == "drive":
            now = time.monotonic()
            dt, last = now - last, now
            v, w = cmd if now - cmd_at < 0.5 else (0.0, 0.0)   # the command watchdog
            pose[0] += v * math.cos(pose[2]) * dt
            pose[1] += v * math.sin(pose[2]) * dt
            pose[2] = math.atan2(math.sin(pose[2] + w * dt), math.cos(pose[2] + w * dt))
            pose_pub.put(wire.encode(wire.Pose(wire.Header(me, drive_epoch, seq, time.time()),
                                               pose[0], pose[1], pose[2], v, w, 0.05, now - t0 + 1.0)))
        elif role == "intruder":
            for v in victims:  # well-formed messages that a victim would accept if they came
                session.put(keys.topic(fleet, v, "cmd"), wire.encode(wire.Cmd(h(v), 0.6, 2.0)))
                session.put(keys.topic(fleet, v, "pose"), wire.encode(
                    wire.Pose(h(v), 9.0, 9.0, 0.0, 0.0, 0.0, 0.01, float(seq))))
                session.put(keys.topic(fleet, v, "state"), wire.encode(wire.State(
                    h(v), (1.0, 1.0), 0.1, 50.0, 50.0, (), (1.0, 1.0), (1.0, 1.0), 1.0, 1.0, 0.0)))
                session.put(keys.topic(fleet, v, "status"), b"intruder status")
            if me >= 0:  # its own keys: allowed by the ACL (positive control)
                session.put(keys.topic(fleet, me, "event"), b"legit event from %d" % me)
    with lock:
        result = {"role": role, "me": me, "peers": peers, "seen": dict(seen),
                  "intruded": dict(intruded), "legit": dict(legit), "alive": sorted(alive), "ever_alive": sorted(ever),
                  "last_state": last_state, "last_status": last_status,
                  "most_neighbours": most_neighbours}
    for t in tokens:
        t.undeclare()
    for s in subs:
        s.undeclare()
    session.close()
    json.dump(result, open(out, "w"), indent=1)
''')


def _render_lab(lab: Lab, tmp_path: Path, router: bool = False) -> tuple[Path, Path, Path]:
    inv_path = _inventory(lab, tmp_path, router)
    t0 = time.perf_counter()
    res = render(load_inventory(inv_path), tmp_path / "bundles", tmp_path / "certs", in_place=True)
    assert time.perf_counter() - t0 < 10
    assert len(res.bundles) == 4 + router
    (tmp_path / "peer.py").write_text(PEER)
    return inv_path, tmp_path / "bundles", tmp_path / "certs"


def _run_peers(lab: Lab, tmp_path: Path, jobs: list[tuple[int, list[str]]], seconds: float):
    procs = []
    for host, args in jobs:
        out = tmp_path / f"h{host}-{args[0]}.json"
        argv = [sys.executable, str(tmp_path / "peer.py"), args[0], args[1], FLEET, args[2],
                str(seconds), str(out), *args[3:]]
        procs.append((out, lab.spawn(host, argv, tmp_path / f"h{host}-{args[0]}.log")))
    results = {}
    for out, p in procs:
        try:
            p.wait(seconds + 20)
        except subprocess.TimeoutExpired:
            lab.stop(p)
        log = out.with_suffix(".log").read_text()
        assert p.returncode == 0, f"{out.name}: exit {p.returncode}\n{log}"
        results[out.stem] = json.loads(out.read_text())
    return results


def test_mtls_and_acl_with_rendered_configs(lab, tmp_path):
    """Raw sessions on the rendered configs: robots hear each other; the foreign-CA host
    connects to nobody; robot 4's certificate cannot write robots 1-3's keys."""
    inv_path, bundles, certs = _render_lab(lab, tmp_path)
    foreign = _foreign_config(lab, bundles, tmp_path)
    operator = _operator_config(lab, inv_path, certs, tmp_path)
    def cfg(rid):
        return str(bundles / f"robot-{rid}" / "zenoh-agent.json5")
    res = _run_peers(lab, tmp_path, [
        (1, ["robot", cfg(1), "1"]), (2, ["robot", cfg(2), "2"]), (3, ["robot", cfg(3), "3"]),
        (4, ["intruder", str(foreign), "-1", "1,2,3"]),
        (5, ["intruder", cfg(4), "4", "1,2,3"]),
        (6, ["monitor", str(operator), "-1"]),
    ], seconds=4.0)
    robots = [res[f"h{k}-robot"] for k in (1, 2, 3)]
    foreign_r, stolen, monitor = res["h4-intruder"], res["h5-intruder"], res["h6-monitor"]
    for r in robots:
        me = r["me"]
        others = [k for k in (1, 2, 3) if k != me]
        for k in others:   # every robot hears every other robot's state
            assert r["legit"].get(f"swarm/{FLEET}/{k}/state", 0) > 10, (me, r["legit"])
            assert f"swarm/{FLEET}/{k}/alive/agent" in r["ever_alive"], (me, r["ever_alive"])
        assert r["intruded"] == {}, (me, r["intruded"])
        assert not any(a.endswith("alive/drive") for a in r["ever_alive"]), r["ever_alive"]
        assert r["peers"] >= 3          # the two other robots and robot 4's laptop (+ operator)
        # robot 4's laptop may write its own keys: the positive control arrives
        assert r["legit"].get(f"swarm/{FLEET}/4/event", 0) > 10
    assert foreign_r["peers"] == 0, "a certificate of another CA must not connect"
    assert stolen["peers"] >= 3, "robot 4's valid certificate connects"
    assert monitor["intruded"] == {}, monitor["intruded"]
    assert sum(monitor["legit"].values()) > 30
    assert monitor["peers"] >= 3


def test_agents_converge_and_intruders_inject_nothing(lab, tmp_path):
    """Three laptops run the real agent (``swarm agent`` with the rendered agent.toml) and a
    unicycle drive on the bridge's Zenoh config (standing in for the bridge and the Kobuki); the
    fleet converges; neither intruder gets a single message accepted."""
    import importlib.util

    if importlib.util.find_spec("swarm.runtime") is None:
        pytest.skip("swarm agent (swarm/runtime.py) is not there yet")
    inv_path, bundles, certs = _render_lab(lab, tmp_path)
    foreign = _foreign_config(lab, bundles, tmp_path)
    operator = _operator_config(lab, inv_path, certs, tmp_path)
    # Load (or, on a cold cache, compile and store) the compiled kernels once here, so that the
    # three agents load them from the cache instead of compiling them side by side.
    from swarm.config import load_agent_config
    from swarm.runtime import build_agent, warm_up

    warm_up(build_agent(load_agent_config(bundles / "robot-1" / "agent.toml"))[0])
    exe = Path(sys.executable).parent
    swarm_exe = shutil.which("swarm", path=str(exe)) or "swarm"
    seconds = 10.0
    daemons = []
    poses = {r["id"]: r["pose"] for r in tomllib.loads(
        (bundles / "robot-1" / "scenario.toml").read_text())["robots"]}
    for rid in (1, 2, 3):
        b = bundles / f"robot-{rid}"
        daemons.append(lab.spawn(rid, [
            sys.executable, str(tmp_path / "peer.py"), "drive", str(b / "zenoh-bridge.json5"),
            FLEET, str(rid), "120", str(tmp_path / f"drive-{rid}.json"),
            ",".join(map(str, poses[rid]))], tmp_path / f"drive-{rid}.log"))
        daemons.append(lab.spawn(rid, [swarm_exe, "agent", "--id", str(rid), "--config",
                                       str(b / "agent.toml")], tmp_path / f"agent-{rid}.log"))
    try:
        t0 = time.monotonic()
        def up():
            return all(" up: " in (tmp_path / f"agent-{r}.log").read_text() for r in (1, 2, 3))
        while not up() and time.monotonic() - t0 < 60 and all(p.poll() is None for p in daemons):
            time.sleep(0.2)
        startup_s = time.monotonic() - t0
        assert up(), (f"the agents did not come up within {startup_s:.0f} s; exit codes "
                      f"{[p.poll() for p in daemons]}")
        res = _run_peers(lab, tmp_path, [
            (4, ["intruder", str(foreign), "-1", "1,2,3"]),
            (5, ["intruder", str(bundles / "robot-4" / "zenoh-agent.json5"), "4", "1,2,3"]),
            (6, ["monitor", str(operator), "-1"]),
        ], seconds=seconds)
    finally:
        codes = {i: lab.stop(p) for i, p in enumerate(daemons)}
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(tmp_path.glob("*.log")))
    monitor, foreign_r, stolen = res["h6-monitor"], res["h4-intruder"], res["h5-intruder"]
    assert all(c == 0 for c in codes.values()), (codes, logs)
    assert foreign_r["peers"] == 0
    assert stolen["peers"] >= 3
    # 0 messages from the intruders reached the operator (who hears everything of the fleet)
    assert monitor["intruded"] == {}, monitor["intruded"]
    gaps = {}
    for rid in (1, 2, 3):
        st = monitor["last_status"].get(f"agent-{rid}")
        assert st is not None, (monitor["last_status"].keys(), logs)
        assert st["steps"] > 20, (rid, st)
        assert st["accepted_state"] > 20, (rid, st)   # it hears its two neighbours
        # its cell was bounded by the others' (not necessarily at the last status: on a loaded
        # machine a starved agent may last have held its peers as silent obstacles, which bound
        # no cell)
        assert monitor["most_neighbours"][f"agent-{rid}"] >= 1, (rid, st, monitor["last_state"],
                                                                  logs)
        assert st["duplicate_id"] == 0, (rid, st)     # nobody else spoke on its state key
        assert st["rejected"] == 0, (rid, st)         # nothing malformed reached it either
        assert f"swarm/{FLEET}/{rid}/alive/agent" in monitor["alive"]
        assert f"swarm/{FLEET}/{rid}/alive/drive" in monitor["alive"]
        point, target, _ = monitor["last_state"][str(rid)]
        gaps[rid] = ((point[0] - target[0]) ** 2 + (point[1] - target[1]) ** 2) ** 0.5
        assert gaps[rid] < 0.25, (rid, point, target)   # close to its cell's centroid
    # the intruders' liveliness tokens on robots 1-3's keys never appeared
    assert sorted(monitor["ever_alive"]) == sorted(
        f"swarm/{FLEET}/{r}/alive/{role}" for r in (1, 2, 3) for role in ("agent", "drive"))
    print(f"agents up after {startup_s:.1f} s; |P - C| at the end: "
          + ", ".join(f"robot {r} {g:.3f} m" for r, g in gaps.items()))
    print(json.dumps({r: monitor["last_status"][f"agent-{r}"] for r in (1, 2, 3)}, indent=1))


def test_router_forwards_the_fleet_and_keeps_the_acl(lab, tmp_path):
    """Robots as clients of a rendered router (``deploy router``): they hear each other only
    through it; robot 4's certificate still cannot write robots 1-3's keys; the foreign-CA
    host reaches nothing."""
    inv_path, bundles, certs = _render_lab(lab, tmp_path, router=True)
    router = lab.spawn(6, [sys.executable, "-m", "deploy", "router", "--config",
                           str(bundles / "router-hq" / "router.json5")], tmp_path / "router.log")
    foreign = _foreign_config(lab, bundles, tmp_path)
    cfg = json.loads(foreign.read_text())
    # a peer (a client whose only router refuses it would just exit: that is rejection too)
    cfg.update(mode="peer", listen={"endpoints": [f"tls/{lab.address(4)}:{PORT}"]},
               connect={"endpoints": [f"tls/{lab.address(6)}:{PORT}"]})
    foreign.write_text(json.dumps(cfg))
    t0 = time.monotonic()
    while "up with" not in (tmp_path / "router.log").read_text() and time.monotonic() - t0 < 20:
        assert router.poll() is None, (tmp_path / "router.log").read_text()
        time.sleep(0.1)
    def cfgs(rid):
        return str(bundles / f"robot-{rid}" / "zenoh-agent.json5")
    try:
        res = _run_peers(lab, tmp_path, [
            (1, ["robot", cfgs(1), "1"]), (2, ["robot", cfgs(2), "2"]),
            (3, ["robot", cfgs(3), "3"]),
            (4, ["intruder", str(foreign), "-1", "1,2,3"]),
            (5, ["intruder", cfgs(4), "4", "1,2,3"]),
        ], seconds=4.0)
    finally:
        code = lab.stop(router)
    assert code == 0, (tmp_path / "router.log").read_text()
    for k in (1, 2, 3):
        r = res[f"h{k}-robot"]
        assert r["peers"] == 1                           # the router only
        for j in (1, 2, 3):
            if j != k:
                assert r["legit"].get(f"swarm/{FLEET}/{j}/state", 0) > 10, (k, r["legit"])
                assert f"swarm/{FLEET}/{j}/alive/agent" in r["ever_alive"]
        assert r["intruded"] == {}, (k, r["intruded"])
        assert r["legit"].get(f"swarm/{FLEET}/4/event", 0) > 10   # robot 4 on its own keys
    assert res["h4-intruder"]["peers"] == 0
    assert res["h5-intruder"]["peers"] == 1
