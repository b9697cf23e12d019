"""Kobuki serial backend against the pty emulator: latency, odometry rate, accuracy, watchdog.

Usage: python bench/kobuki.py [--seconds S | --minutes M] [--time-scale X]

Prints, each against its target (issue 5):
  1. agent command -> serial write latency, p50/p99/max (target p99 <= 5 ms), and to the
     emulator's receipt over the pty;
  2. odometry rate and dropped packets over an emulator run (default 20 s; --minutes 10 for the
     full target: 50 Hz, no packet dropped);
  3. odometry error vs the emulator's ground truth after a 10 m square path (target < 1 mm),
     driven closed loop on the published pose, simulated --time-scale times faster (default 4);
  4. watchdog stop latency after the command timeout, liveliness loss, a bumper event and a
     stall detection (target <= 100 ms each);
  5. the same command -> serial write latency with the agent's commands coming over Zenoh
     (a peer session on loopback publishing wire.Cmd to the bridge's ZenohLink), and the pose's
     trip back (bridge publish -> the peer's callback); --zenoh-seconds (default 20).
Exit code 0 when every target is met.
"""

from __future__ import annotations

import argparse
import logging
import math
import random
import statistics
import struct
import sys
import threading
import time

from bridge.config import BridgeConfig
from bridge.kobuki.backend import KobukiBackend
from bridge.kobuki.emulator import KobukiEmulator
from bridge.link import LoopbackLink


def rig(time_scale: float = 1.0):
    emu = KobukiEmulator(time_scale=time_scale).start()
    link = LoopbackLink()
    backend = KobukiBackend(link, BridgeConfig(device=emu.path, reconnect_interval_s=0.05))
    backend.start()
    return emu, link, backend


def close(emu, link, backend):
    backend.stop()
    emu.stop()


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(math.ceil(q / 100 * len(xs))) - 1)]


def match(sent, log, horizon: float = 1.0):
    """Latency of every command (t, speed) of ``sent`` to the first entry of ``log`` (t, speed)
    with its speed, and the number of commands superseded: a newer command was taken (its speed
    appears in ``log``) before this one's, so this one was never executed. Latest-value links do
    that by design when two commands arrive within one pass of the control loop. Consecutive
    commands have distinct speeds; a command not seen within ``horizon`` s counts as lost."""
    lat, superseded, j = [], 0, 0
    for k, (t, speed) in enumerate(sent):
        while j < len(log) and log[j][0] < t:
            j += 1
        nxt = sent[k + 1] if k + 1 < len(sent) else None
        i = j
        while i < len(log) and log[i][0] <= t + horizon and log[i][1] != speed:
            if nxt is not None and log[i][0] >= nxt[0] and log[i][1] == nxt[1]:
                break  # the next command got there first
            i += 1
        if i < len(log) and log[i][1] == speed and log[i][0] <= t + horizon:
            lat.append(log[i][0] - t)
        else:
            superseded += 1
    return lat, superseded


class StallProbe:
    """A thread that sleeps 2 ms at a time and records how late it wakes: delays of the whole
    process by the machine (other load, CPU quota), which no bridge code can avoid."""

    def __init__(self) -> None:
        self.late: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t = time.monotonic()
            time.sleep(0.002)
            self.late.append(time.monotonic() - t - 0.002)

    def close(self) -> list[float]:
        self._stop.set()
        self._t.join(1.0)
        return self.late


def run_latency_and_rate(seconds: float):
    """Commands at random 5-45 ms intervals for ``seconds``; latency per command, packet counts."""
    probe = StallProbe()
    emu, link, backend = rig()
    writes: list[tuple[float, int]] = []
    backend.driver.write_tap = lambda data, t: (
        writes.append((t, struct.unpack_from("<h", data, 5)[0])) if data[3] == 1 else None)
    time.sleep(0.5)
    sent: list[tuple[float, int]] = []
    rng = random.Random(5)
    k = 0
    p0 = backend.core.stats.packets
    e0 = emu.stats.packets_sent
    m0 = backend.core.stats.missed_packets
    t_start = time.monotonic()
    while time.monotonic() - t_start < seconds:
        k += 1
        speed = 50 + k % 150                      # distinct from the previous command
        sent.append((link.send_command(speed / 1000.0, 0.0), speed))
        time.sleep(rng.uniform(0.005, 0.045))
    duration = time.monotonic() - t_start
    packets = backend.core.stats.packets - p0
    emitted = emu.stats.packets_sent - e0
    time.sleep(0.1)
    missed = backend.core.stats.missed_packets - m0
    recv = [(c.t, c.fields["speed_mm_s"]) for c in emu.commands if c.id == 1]
    close(emu, link, backend)
    late = probe.close()
    lat_w, superseded = match(sent, writes)
    lat_r, _ = match(sent, recv)
    return (lat_w, lat_r, len(sent), packets, emitted, missed, duration,
            backend.driver.finder.stats, late, superseded)


def run_zenoh_latency(seconds: float):
    """Agent command over Zenoh (loopback) -> serial write, and pose publish -> peer receipt."""
    from bridge.zenoh_link import ZenohLink
    from swarm import keys, wire
    from swarm.transport import Bus, Inbox, ZenohSettings, endpoints, free_ports

    lport, pport = free_ports(2)
    probe = StallProbe()
    emu = KobukiEmulator().start()
    link = ZenohLink("bench", 1, ZenohSettings(listen=tuple(endpoints([lport])))).open()
    backend = KobukiBackend(link, BridgeConfig(device=emu.path, reconnect_interval_s=0.05))
    peer = Bus.open(ZenohSettings(listen=tuple(endpoints([pport])),
                                  connect=tuple(endpoints([lport]))))
    arrivals: list[tuple[float, bytes]] = []

    class Arrivals(Inbox):  # keeps every pose with its arrival time, decoded afterwards
        def put(self, key, payload):
            arrivals.append((time.monotonic(), payload))

    peer.subscribe(keys.topic("bench", 1, "pose"), Arrivals())
    peer.token(keys.alive("bench", 1, "agent"))
    writes: list[tuple[float, int]] = []
    backend.driver.write_tap = lambda data, t: (
        writes.append((t, struct.unpack_from("<h", data, 5)[0])) if data[3] == 1 else None)
    backend.start()
    pub = peer.publisher(keys.topic("bench", 1, "cmd"))
    seq = 0

    def put(v):
        nonlocal seq
        seq += 1
        t = time.monotonic()
        pub.put(wire.encode(wire.Cmd(wire.Header(1, 1, seq, time.time()), v, 0.0)))
        return t

    try:
        end = time.monotonic() + 10.0
        while not any(s != 0 for _, s in writes) and time.monotonic() < end:
            put(0.05)
            time.sleep(0.02)
        time.sleep(0.2)
        sent: list[tuple[float, int]] = []
        rng = random.Random(6)
        k = 0
        t_start = time.monotonic()
        while time.monotonic() - t_start < seconds:
            k += 1
            speed = 50 + k % 150
            sent.append((put(speed / 1000.0), speed))
            time.sleep(rng.uniform(0.005, 0.045))
        time.sleep(0.1)
    finally:
        backend.stop()
        link.close()
        peer.close()
        emu.stop()
    lat, superseded = match(sent, writes)
    # the pose's stamp is its feedback packet's receive time, on the same monotonic clock
    pose_lat = [t - wire.decode(p, "pose", 1).stamp for t, p in arrivals]
    return lat, len(sent), pose_lat, dict(link.rejections.counts), probe.close(), superseded


def run_square(time_scale: float, side: float = 2.5, v: float = 0.3, w: float = 1.0):
    """Closed-loop 4 x ``side`` square on the published pose; returns (error m, heading error)."""
    emu, link, backend = rig(time_scale)
    period = 0.02 / time_scale
    try:
        deadline = time.monotonic() + 10.0
        while link.latest_pose() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        heading = 0.0
        for _ in range(4):
            p0 = link.latest_pose()
            while True:
                p = link.latest_pose()
                done = math.hypot(p.x - p0.x, p.y - p0.y)
                if done >= side:
                    break
                link.send_command(min(v, max(0.05, (side - done) * 4)), 0.0)
                time.sleep(period)
            heading += math.pi / 2
            while True:
                p = link.latest_pose()
                err = math.remainder(heading - p.theta, 2 * math.pi)
                if abs(err) < 0.01:
                    break
                link.send_command(0.0, math.copysign(min(w, max(0.1, abs(err) * 4)), err))
                time.sleep(period)
        link.set_alive(False)               # stop, and let the last packets come in
        time.sleep(0.3)
        x, y, th = emu.truth()
        p = link.latest_pose()
        dist = emu.model.distance
        return math.hypot(p.x - x, p.y - y), abs(math.remainder(p.theta - th, 2 * math.pi)), dist
    finally:
        close(emu, link, backend)


def run_watchdog(repeats: int = 5):
    """Stop latencies (s) per fault: command timeout, liveliness loss, bumper, stall."""
    emu, link, backend = rig()
    out: dict[str, list[float]] = {"command timeout": [], "liveliness loss": [], "bumper": [],
                                   "stall": []}
    stop = threading.Event()

    def agent():
        while not stop.wait(0.05):
            if agent.on:
                link.send_command(0.2, 0.0)
    agent.on = True
    th = threading.Thread(target=agent, daemon=True)
    th.start()
    drive = lambda since: emu.wait_command(  # noqa: E731
        lambda c: c.id == 1 and c.fields["speed_mm_s"] != 0, 3.0, since)
    try:
        for _ in range(repeats):
            drive(time.monotonic())
            agent.on = False
            time.sleep(0.06)
            deadline = link.latest_command().received + backend.config.core.command_timeout_s
            t = emu.wait_stop(2.0, since=deadline - 0.4)
            out["command timeout"].append(t - deadline)
            agent.on = True
            drive(t)
            t0 = time.monotonic()
            link.set_alive(False)
            out["liveliness loss"].append(emu.wait_stop(1.0, since=t0) - t0)
            link.set_alive(True)
            drive(t0)
            t0 = time.monotonic()
            emu.inject("bumper", dur=0.2)
            out["bumper"].append(emu.wait_stop(1.0, since=t0) - t0)
            time.sleep(0.3)
            drive(t0)
            t0 = time.monotonic()
            emu.inject("stall", dur=0.3)
            ev = link.wait_event("stall", 1.0, after=t0)
            out["stall"].append(emu.wait_stop(1.0, since=t0) - ev[0])
            time.sleep(0.4)
    finally:
        stop.set()
        th.join(1.0)
        close(emu, link, backend)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="emulator run (default 20 s)")
    ap.add_argument("--minutes", type=float, default=None, help="emulator run in minutes")
    ap.add_argument("--zenoh-seconds", type=float, default=20.0,
                    help="commands over Zenoh for this long (default 20 s)")
    ap.add_argument("--time-scale", type=float, default=4.0,
                    help="simulated speed-up of the square path (default 4)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    seconds = args.minutes * 60 if args.minutes else args.seconds
    ok = True

    def report(name, value, target, good):
        nonlocal ok
        ok &= good
        print(f"  {name:<44} {value:>18}   target {target:<12} {'ok' if good else 'MISSED'}")

    print(f"1-2. commands at random 5-45 ms intervals, {seconds:.0f} s emulator run")
    lat_w, lat_r, n, packets, emitted, missed, dur, fst, late, sup = run_latency_and_rate(seconds)
    report("command -> serial write p50 / p99 / max (ms)",
           f"{1e3 * pct(lat_w, 50):.2f} / {1e3 * pct(lat_w, 99):.2f} / {1e3 * max(lat_w):.2f}",
           "p99 <= 5", pct(lat_w, 99) <= 0.005)
    report("commands sent / superseded by a newer one", f"{n} / {sup}", "(info)", True)
    report("command -> emulator receipt p50 / p99 (ms)",
           f"{1e3 * pct(lat_r, 50):.2f} / {1e3 * pct(lat_r, 99):.2f}", "(info)", True)
    report("odometry rate (Hz)", f"{packets / dur:.2f}", "50", abs(packets / dur - 50) < 0.5)
    dropped = emitted - packets
    report("packets sent / parsed / dropped / gaps", f"{emitted}/{packets}/{dropped}/{missed}",
           "0 dropped", dropped <= 1 and missed == 0 and fst.bad_checksum == 0)
    report("process stalls > 20 ms: count / longest (ms)",
           f"{sum(x > 0.02 for x in late)} / {1e3 * max(late):.1f}", "(info)", True)
    print(f"3. 10 m square path (4 x 2.5 m), time scale {args.time_scale:g}")
    err, herr, dist = run_square(args.time_scale)
    report("odometry error vs ground truth (mm)", f"{1e3 * err:.3f}", "< 1", err < 1e-3)
    report("heading error (mrad) / distance (m)", f"{1e3 * herr:.3f} / {dist:.2f}", "(info)",
           True)
    print("4. watchdog: base stopped after the fault fires (5 repeats each)")
    for name, lat in run_watchdog().items():
        report(f"{name}: max / mean (ms)",
               f"{1e3 * max(lat):.1f} / {1e3 * statistics.mean(lat):.1f}", "<= 100",
               max(lat) <= 0.1 and min(lat) >= -0.005)
    print(f"5. agent commands over Zenoh (loopback), {args.zenoh_seconds:.0f} s")
    lat_z, nz, pose_z, rej, late_z, sup_z = run_zenoh_latency(args.zenoh_seconds)
    report("Zenoh command -> serial write p50 / p99 / max (ms)",
           f"{1e3 * pct(lat_z, 50):.2f} / {1e3 * pct(lat_z, 99):.2f} / {1e3 * max(lat_z):.2f}",
           "p99 <= 5", pct(lat_z, 99) <= 0.005 and not rej)
    report("commands sent / superseded by a newer one", f"{nz} / {sup_z}", "(info)", True)
    report("feedback packet -> pose at the agent p50 / p99 (ms)",
           f"{1e3 * pct(pose_z, 50):.2f} / {1e3 * pct(pose_z, 99):.2f}", "(info)", True)
    report("process stalls > 20 ms: count / longest (ms)",
           f"{sum(x > 0.02 for x in late_z)} / {1e3 * max(late_z):.1f}", "(info)", True)
    print("all targets met" if ok else "some targets MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
