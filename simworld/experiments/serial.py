"""The serial-device-loss experiment: one real agent process and one ``swarm-bridge kobuki`` process
against the Kobuki emulator (``bridge.kobuki.emulator.KobukiEmulator``, the class behind
``swarm-bridge kobuki-emulator``, run here on a thread of the experiment process so that its received
commands can be read with the emulator's own API, as tests/test_kobuki_e2e.py does).

Timeline. The emulator's side (commands received, monotonic clock) is read here; the bridge's
side (what it saw and when) from its log, whose time stamps have 1 ms resolution. So no
figure depends on the delivery of a Zenoh message to this process, which a loaded machine can
delay or drop.

1. The agent drives the robot: a lone robot in a 10 x 10 m square, far from its centroid.
2. 1 s later the emulated device disappears for ``severity`` s. The bridge must:
   - see it: ``loss_detect_ms`` is its logged ``serial_error`` or ``device_lost`` event after
     the loss. ``loss_event_ms`` is the arrival here of that event on ``swarm/F/1/event``
     (None when the message never came: ``loss_event_delivered``);
   - reconnect: ``reconnected``, and ``reconnect_after_return_s`` counted from when the device
     came back;
   - send a stop as its first BaseControl on the new device (``stop_first_after_reconnect``);
   - drive again on the agent's next commands (``resumed_s``, after the reconnect).
3. 1 s later the agent is frozen (SIGSTOP). The bridge logs its watchdog firing (``event stop
   command_timeout``), and the figure ``watchdog_stop_ms`` runs from that to the first (0, *)
   BaseControl the emulator receives. No nonzero BaseControl may follow until the agent is
   resumed (SIGCONT): ``moved_after_watchdog``. ``watchdog_late_ms`` checks the watchdog's
   own timing: when it fired, against ``command_timeout_s`` after the last command that this
   process's subscriber saw. It is reported, not judged.
4. Agent and bridge get SIGTERM and must exit 0.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

from tomli_w import dumps

from simworld.experiments.suite import Run, Suite
from swarm import keys, lifeline, wire
from swarm.transport import Bus, Liveliness, ZenohSettings, endpoints, free_ports

COMMAND_TIMEOUT_S = 0.5
RECONNECT_INTERVAL_S = 0.2
START_POSE = (0.8, 0.8, 0.0)


class _Log:
    """Every sample of a key, with its arrival time (``Bus.subscribe`` needs ``put``)."""

    def __init__(self) -> None:
        self.items: list[tuple[float, str, bytes]] = []
        self.lock = threading.Lock()

    def put(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.items.append((time.monotonic(), key, payload))

    def snapshot(self) -> list[tuple[float, str, bytes]]:
        with self.lock:
            return list(self.items)


def _events(log: _Log, robot: int) -> list[tuple[float, str, str]]:
    out = []
    for t, _, p in log.snapshot():
        try:
            e = wire.decode(p, "event", robot)
        except wire.WireError:
            continue
        out.append((t, e.event, e.detail))
    return out


def _wait(pred, timeout: float, step: float = 0.005):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return None


def _scenario(suite: Suite) -> dict:
    import tomllib

    from swarm.mission.scenario import resolve_scenario

    data = tomllib.loads(resolve_scenario(suite.scenario).read_text())
    for k in ("network", "faults", "density"):
        data.pop(k, None)
    data["name"] = "serial-loss"
    data["workspace"] = {"polygon": [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]}
    data["robots"] = [{"id": 1, "pose": list(START_POSE), "gain": [1.0, 1.0], "radius": 0.05}]
    return data


def run_serial(run: Run, out: Path, suite: Suite) -> dict:
    """One serial-device-loss run (see the module docstring); its metrics."""
    from bridge.kobuki.emulator import KobukiEmulator

    assert run.severity is not None  # a serial_loss case's severity is the loss duration (s)
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    fleet = f"ser{os.getpid()}x{time.time_ns() % 100000}"
    sc_path = out / "scenario.toml"
    sc_path.write_text(dumps(_scenario(suite)))
    p_agent, p_bridge = free_ports(2)
    ep_agent, ep_bridge = endpoints([p_agent])[0], endpoints([p_bridge])[0]
    emu = KobukiEmulator(out / "kobuki", seed=1 + run.seed_index).start()
    (out / "bridge.toml").write_text(dumps({
        "fleet": fleet, "robot": 1,
        "zenoh": {"listen": [ep_bridge], "multicast": False, "lease_ms": suite.lease_ms},
        "kobuki": {"device": emu.path, "command_timeout_s": COMMAND_TIMEOUT_S,
                   "initial_pose": list(START_POSE),
                   "reconnect_interval_s": RECONNECT_INTERVAL_S}}))
    (out / "agent.toml").write_text(dumps({
        "fleet": fleet, "robot": 1, "scenario": str(sc_path),
        "zenoh": {"listen": [ep_agent], "connect": [ep_bridge], "multicast": False,
                  "lease_ms": suite.lease_ms}}))
    procs: dict[str, subprocess.Popen] = {}
    m: dict = {"loss_s": run.severity, "command_timeout_s": COMMAND_TIMEOUT_S,
               "reconnect_interval_s": RECONNECT_INTERVAL_S}
    bus = None

    def spawn(name: str, module: str, args: list[str]) -> None:
        """``python -m module args`` through ``swarm.lifeline``: it dies with this process."""
        with open(out / "logs" / f"{name}.log", "ab") as fh:
            procs[name] = subprocess.Popen(
                lifeline.child_argv(name, module, args), stdout=fh, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, start_new_session=True,
                env=dict(os.environ, PYTHONUNBUFFERED="1", **lifeline.parent_env()))

    try:
        spawn("bridge", "bridge.cli", ["kobuki", "--robot", "1", "--config",
                                       str(out / "bridge.toml")])
        spawn("agent", "swarm.cli", ["agent", "--id", "1", "--config",
                                     str(out / "agent.toml")])
        bus = Bus.open(ZenohSettings(connect=(ep_bridge, ep_agent), lease_ms=suite.lease_ms))
        cmds, events, live = _Log(), _Log(), Liveliness()
        bus.subscribe(keys.topic(fleet, 1, "cmd"), cmds)
        bus.subscribe(keys.topic(fleet, 1, "event"), events)
        bus.watch(keys.every_alive(fleet, "agent"), live)
        t_drive = emu.wait_command(lambda c: c.id == 1 and c.fields["speed_mm_s"] != 0, 180.0)
        if t_drive is None:
            raise RuntimeError("the robot never drove (logs: " + str(out / "logs") + ")")
        wall = time.time() - time.monotonic()  # monotonic -> wall clock offset (s)
        time.sleep(1.0)
        # -- device loss: the emulator's side is read here, the bridge's from its log ---------
        t_loss = time.monotonic()
        emu.inject("loss", dur=run.severity)
        back_at = t_loss + run.severity
        first = emu.wait_command(lambda c: c.id == 1, 10.0 + run.severity, since=back_at)
        again = emu.wait_command(lambda c: c.id == 1 and c.fields["speed_mm_s"] != 0, 10.0,
                                 since=back_at)
        m["stop_first_after_reconnect"] = first is not None and first.fields["speed_mm_s"] == 0
        # -- command watchdog ---------------------------------------------------------------
        time.sleep(1.0)
        driving = emu.base_controls(time.monotonic() - 0.1)
        m["driving_at_freeze"] = bool(driving) and driving[-1][1] != 0
        os.kill(procs["agent"].pid, signal.SIGSTOP)
        t_freeze = time.monotonic()
        stop = emu.wait_stop(3.0, since=t_freeze)
        time.sleep(1.2)  # past the lease: the agent's liveliness goes too
        after = [sp for t, sp, _ in emu.base_controls(stop if stop is not None else t_freeze)
                 if sp != 0]
        m["moved_after_watchdog"] = len(after)
        sent = [t for t, _, _ in cmds.snapshot() if t <= t_freeze + 0.05]
        t_last = max(sent) if sent else None
        os.kill(procs["agent"].pid, signal.SIGCONT)
        back = emu.wait_command(lambda c: c.id == 1 and c.fields["speed_mm_s"] != 0, 10.0,
                                since=time.monotonic())
        m["drives_after_resume"] = back is not None
        ev = _events(events, 1)
        lost = next((e for e in ev if e[0] >= t_loss and e[1] in ("serial_error",
                                                                   "device_lost")), None)
        m["loss_event_ms"] = None if lost is None else round((lost[0] - t_loss) * 1e3, 1)
        m["events_after_loss"] = [[round(t - t_loss, 3), k, d[:80]] for t, k, d in ev
                                  if t >= t_loss - 0.5][:12]
        m["base_commands"] = len(emu.base_controls())
        m["emulator_losses"] = emu.stats.losses
    finally:
        if bus is not None:
            bus.close()
        exits: dict[str, int | str] = {}
        for name in ("agent", "bridge"):
            p = procs.get(name)
            if p is None:
                continue
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.send_signal(signal.SIGTERM)
            try:
                exits[name] = p.wait(15.0)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
                exits[name] = "killed"
        emu.stop()
    m["exits"] = exits
    m["crashes"] = sum(1 for v in exits.values() if v != 0)
    if "loss_event_ms" in m:
        log_path = out / "logs" / "bridge.log"
        w_loss = t_loss + wall
        seen = _logged(log_path, ("serial_error", "device_lost"), w_loss - 0.005)
        m["loss_detect_ms"] = None if seen is None else round((seen - w_loss) * 1e3, 1)
        m["loss_event_delivered"] = m["loss_event_ms"] is not None
        up = _logged(log_path, ("device_connected",), w_loss)
        m["reconnected"] = up is not None
        if up is not None:
            m["reconnect_after_return_s"] = round(up - (back_at + wall), 3)
            m["resumed_s"] = None if again is None else round(again.t + wall - up, 3)
        fired = _logged(log_path, ("stop",), t_freeze + wall - 0.005, "command_timeout")
        m["watchdog_fired_after_freeze_s"] = None if fired is None else \
            round(fired - (t_freeze + wall), 3)
        m["watchdog_stop_ms"] = None if fired is None or stop is None else \
            round((stop + wall - fired) * 1e3, 1)
        if fired is not None and t_last is not None:
            # the watchdog's own timing: it should fire command_timeout_s after the last
            # command (as seen by this process's subscriber, a little after the bridge)
            m["watchdog_late_ms"] = round((fired - (t_last + wall + COMMAND_TIMEOUT_S)) * 1e3,
                                          1)
    return m


def _logged(path: Path, kinds: tuple[str, ...], since_wall: float,
            detail: str | None = None) -> float | None:
    """Wall time (s) of the bridge's first logged event of ``kinds`` after ``since_wall``: its
    own record of when it saw the fault, independent of the delivery of its event message.
    Log lines start with the local time to the millisecond ('2026-12-14 21:42:14,971')."""
    from datetime import datetime

    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in lines:
        if not any(f"event {k} " in line for k in kinds):
            continue
        if detail is not None and detail not in line.split(" event ", 1)[-1]:
            continue
        try:
            t = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
        except ValueError:
            continue
        if t >= since_wall:
            return t
    return None
