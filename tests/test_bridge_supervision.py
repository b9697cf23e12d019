"""Supervision of the serial backend's control thread (bridge.backend): a control loop that
raises stops the robot at once and the serial reader, which re-sends the current command after
every feedback packet, must not drive it again until the loop runs and a fresh command arrives;
repeated failures end ``run`` with exit code 3. The emulator runs over a real pty."""

import threading
import time

from loopback_agent import LoopbackAgent as Agent

from bridge.backend import CONTROL_FAILED_EXIT, CONTROL_MAX_FAILURES, CONTROL_RESTART_S
from bridge.config import BridgeConfig
from bridge.kobuki.backend import KobukiBackend
from bridge.kobuki.emulator import KobukiEmulator
from bridge.link import LoopbackLink

LIMIT = 0.1  # s


def _driving(c):
    return c.id == 1 and c.fields["speed_mm_s"] != 0


def test_a_failing_control_loop_stops_the_kobuki_until_it_runs_again():
    emu = KobukiEmulator().start()
    link = LoopbackLink()
    backend = KobukiBackend(link, BridgeConfig(device=emu.path, reconnect_interval_s=0.05))
    backend.start()
    agent = Agent(link)
    try:
        assert emu.wait_command(_driving, 5.0) is not None, "the robot never drove"
        real, armed = backend._poll_link, threading.Event()

        def poll():
            if armed.is_set():
                armed.clear()
                raise RuntimeError("injected control failure")
            return real()

        backend._poll_link = poll
        t0 = time.monotonic()
        armed.set()
        t_stop = emu.wait_stop(1.0, since=t0)
        assert t_stop is not None and t_stop - t0 <= LIMIT, t_stop and t_stop - t0
        again = emu.wait_command(_driving, 2.0, since=t_stop)
        assert again is not None, "no drive after the control loop was restarted"
        # The reader re-sent at 50 Hz meanwhile: only stops until the restart and a new command.
        assert again.t - t_stop >= CONTROL_RESTART_S - 0.01
        assert all(s == 0 for t, s, _ in emu.base_controls(t_stop) if t < again.t)
        assert backend.stats.control_failures == 1 and backend.failure is None
        assert any(k == "control_failure" for _, k, _ in link.events)
    finally:
        agent.close()
        backend.stop()
        emu.stop()


def test_a_kobuki_control_loop_that_keeps_failing_ends_run_with_exit_code_3():
    emu = KobukiEmulator().start()
    link = LoopbackLink()
    backend = KobukiBackend(link, BridgeConfig(device=emu.path, reconnect_interval_s=0.05))

    def poll():
        raise RuntimeError("injected control failure")

    backend._poll_link = poll
    agent = Agent(link)
    try:
        result = {}
        t = threading.Thread(target=lambda: result.update(code=backend.run(threading.Event())))
        t.start()
        t.join(20.0)
        assert not t.is_alive(), "run() did not end"
        assert result["code"] == CONTROL_FAILED_EXIT
        assert backend.stats.control_failures == CONTROL_MAX_FAILURES
        assert all(s == 0 for _, s, _ in emu.base_controls())
    finally:
        agent.close()
        emu.stop()
