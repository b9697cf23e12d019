"""An injector started with the fleet begins at its fault's time (simworld.fleet.inject.Begin):
it waits for the launcher's start file, then for ``at_s`` wall seconds after the start in it."""

import threading
import time

import pytest

from simworld.cli import main
from simworld.fleet.inject import Begin


def test_begin_waits_for_the_start_file_then_for_its_offset(tmp_path):
    path = tmp_path / "start_time"
    stop = threading.Event()
    begin = Begin(str(path), 0.3)
    done: list[float] = []
    t = threading.Thread(target=lambda: done.append(time.time()) if begin.wait(stop) else None)
    t.start()
    time.sleep(0.2)
    assert not done  # no start file yet
    start = time.time() + 0.2
    path.write_text(repr(start))
    t.join(5)
    assert done and done[0] >= start + 0.3 - 1e-3


def test_begin_in_the_past_returns_at_once_and_a_stop_ends_the_wait(tmp_path):
    path = tmp_path / "start_time"
    path.write_text(repr(time.time() - 10.0))
    stop = threading.Event()
    t0 = time.monotonic()
    assert Begin(str(path), 1.0).wait(stop)
    assert time.monotonic() - t0 < 0.5
    stop.set()
    assert not Begin(str(tmp_path / "never"), 0.0).wait(stop)
    path.write_text(repr(time.time() + 60.0))
    assert not Begin(str(path), 0.0).wait(stop)


@pytest.mark.parametrize("at", ["nan", "-1", "inf"])
def test_a_bad_offset_is_a_usage_error(tmp_path, at, capsys):
    code = main(["inject", "--fleet", "t", "--mode", "nan", "--robots", "1,2", "--duration", "1",
                 "--start-file", str(tmp_path / "s"), "--at", at])
    assert code == 2
    assert "--at" in capsys.readouterr().err
