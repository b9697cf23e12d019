"""The live view (``swarm view``, ``simworld.outputs.live``) as a process: against a test publisher
(gossip and poses of turtlebot-2's two robots), and as the ``--view`` child of a short fleet.

A small Foxglove WebSocket client (the ws-protocol's handshake, ``subscribe`` and binary
``messageData`` frames, over a raw socket) checks that the scene and metrics topics arrive with
the right content; the PNG frames are checked on disk.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from procs import stop

from swarm import keys, wire
from swarm.transport import Bus, ZenohSettings, endpoints, free_ports


class FoxgloveClient:
    """Just enough of the Foxglove WebSocket protocol (``foxglove.sdk.v1``, which the SDK's
    server speaks, or the older ``foxglove.websocket.v1``) to subscribe and keep messages."""

    def __init__(self, port: int, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.1)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           "Sec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n"
                           "\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self._recv()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head
        assert b"sec-websocket-protocol: foxglove." in head.lower(), head
        self.channels: dict[int, dict] = {}
        self.subscribed: dict[int, str] = {}
        self.messages: dict[str, list[bytes]] = {}

    def _recv(self) -> bytes:
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError("the server closed the connection")
        return data

    def _need(self, n: int) -> bytes:
        while len(self.buf) < n:
            self.buf += self._recv()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def frame(self) -> tuple[int, bytes]:
        """One complete server frame: (opcode, payload); continuation frames are joined."""
        opcode, payload = None, b""
        while True:
            b0, b1 = self._need(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._need(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._need(8))[0]
            mask = self._need(4) if b1 & 0x80 else None
            data = self._need(n)
            if mask:
                data = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
            op = b0 & 0x0F
            if op == 0x9:   # ping
                self.send(0xA, data)
                continue
            opcode = op if op else opcode
            payload += data
            if b0 & 0x80:
                return opcode, payload

    def send(self, opcode: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def collect(self, seconds: float) -> None:
        """Read for ``seconds``: subscribe to every advertised channel, keep every message."""
        end = time.monotonic() + seconds
        self.sock.settimeout(0.5)
        while time.monotonic() < end:
            try:
                op, data = self.frame()
            except TimeoutError:
                continue
            if op == 0x1:
                msg = json.loads(data)
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        self.channels[ch["id"]] = ch
                        sid = len(self.subscribed) + 1
                        self.subscribed[sid] = ch["topic"]
                        new.append({"id": sid, "channelId": ch["id"]})
                    self.send(0x1, json.dumps({"op": "subscribe",
                                               "subscriptions": new}).encode())
            elif op == 0x2 and data[0] == 0x01:   # messageData: sub id, log time, payload
                sid, _ = struct.unpack_from("<IQ", data, 1)
                self.messages.setdefault(self.subscribed[sid], []).append(data[13:])
            elif op == 0x8:
                raise ConnectionError("the server closed the WebSocket")

    def close(self) -> None:
        try:
            self.send(0x8, b"")
        finally:
            self.sock.close()


def _fields(buf: bytes) -> list[tuple[int, bytes | int]]:
    """The top-level (field number, value) pairs of a protobuf message (varint and
    length-delimited values only, which is all a SceneUpdate's first two levels use)."""
    out, i = [], 0

    def varint() -> int:
        nonlocal i
        shift = value = 0
        while True:
            b = buf[i]
            i += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    while i < len(buf):
        tag = varint()
        if tag & 7 == 0:
            out.append((tag >> 3, varint()))
        elif tag & 7 == 2:
            n = varint()
            out.append((tag >> 3, buf[i:i + n]))
            i += n
        elif tag & 7 == 1:
            out.append((tag >> 3, buf[i:i + 8]))
            i += 8
        else:
            raise ValueError(f"wire type {tag & 7}")
    return out


def _scene_ids(msg: bytes) -> tuple[list[str], list[str]]:
    """(entity ids, deleted ids) of a foxglove.SceneUpdate (deletions = 1, entities = 2; the id
    of both is their field 3)."""
    ents, gone = [], []
    for num, sub in _fields(msg):
        ident = next(v.decode() for n, v in _fields(sub) if n == 3)
        (gone if num == 1 else ents).append(ident)
    return ents, gone


def test_view_serves_foxglove_and_writes_png_frames(tmp_path):
    """Two robots gossip (robot 2 stops after a while); the viewer serves the scene and the
    metrics over its WebSocket, recomputes two cells, drops the silent robot, writes PNGs."""
    fleet = f"lv{os.getpid()}"
    pub_port, ws_port = free_ports(2)
    bus = Bus.open(ZenohSettings(listen=tuple(endpoints([pub_port])), lease_ms=1000))
    png = tmp_path / "frames"
    log = open(tmp_path / "view.log", "w")
    view = subprocess.Popen([sys.executable, "-m", "swarm.cli", "view", "--fleet", fleet,
                             "--scenario", "turtlebot-2", "--connect", endpoints([pub_port])[0],
                             "--port", str(ws_port), "--png-dir", str(png), "--every", "0.5",
                             "--hz", "5"], stdout=log, stderr=subprocess.STDOUT)
    log.close()
    client = None
    try:
        pubs = {(r, t): bus.publisher(keys.topic(fleet, r, t)) for r in (1, 2)
                for t in ("state", "pose", "event")}
        epoch, seq = time.time_ns(), 0
        points = {1: (0.6, 0.6), 2: (1.4, 1.4)}

        def send(robots) -> None:
            nonlocal seq
            seq += 1
            for r in robots:
                h = wire.Header(r, epoch, seq, time.time())
                x, y = points[r]
                pubs[(r, "state")].put(wire.encode(wire.State(
                    h, (x, y), 0.1, 0.2, 0.0, (3 - r,), (x + 0.05, y), (0.9, 0.9), 1.5, 1.5,
                    0.1)))
                pubs[(r, "pose")].put(wire.encode(wire.Pose(h, x - 0.1, y, 0.0, 0.0, 0.0, 0.1,
                                                            seq * 0.05)))

        client = FoxgloveClient(ws_port, timeout=60)
        n_agents = lambda: len(json.loads(client.messages["/metrics"][-1])["agents"]) \
            if client.messages.get("/metrics") else 0  # noqa: E731
        end = time.monotonic() + 60
        while n_agents() < 2 and time.monotonic() < end:
            send((1, 2))
            client.collect(0.05)
        assert n_agents() == 2, (tmp_path / "view.log").read_text()
        pubs[(1, "event")].put(wire.encode(wire.Event(wire.Header(1, epoch, 1, time.time()),
                                                      "bumper", "active: left")))
        before = {t: len(m) for t, m in client.messages.items()}
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            send((1, 2))
            client.collect(0.05)
        both = {t: len(m) - before.get(t, 0) for t, m in client.messages.items()}
        metrics_both = json.loads(client.messages["/metrics"][-1])
        end = time.monotonic() + 2.5   # robot 2 falls silent: stale after 1 s
        while time.monotonic() < end:
            send((1,))
            client.collect(0.05)
        metrics_one = json.loads(client.messages["/metrics"][-1])
        assert view.poll() is None, (tmp_path / "view.log").read_text()
    finally:
        if client is not None:
            client.close()
        code = stop(view)
        bus.close()
    out = (tmp_path / "view.log").read_text()
    assert code == 0, out
    assert set(client.messages) == {"/workspace", "/robots", "/uncertainty", "/centroids",
                                    "/cells", "/metrics", "/tf", "/log"}, (client.channels, out)
    logs = b"".join(client.messages["/log"])
    assert b"robot 2 lost" in logs and b"joined" in logs and b"bumper active: left" in logs
    topics = {ch["topic"]: ch for ch in client.channels.values()}
    assert topics["/cells"]["schemaName"] == "foxglove.SceneUpdate"
    assert all(n >= 5 for t, n in both.items() if t != "/log"), both  # 5 a second: 15 in 3 s
    assert [a["id"] for a in metrics_both["agents"]] == [1, 2]
    a1 = metrics_both["agents"][0]
    assert a1["weight"] == pytest.approx(0.2) and a1["k_hat_x"] == pytest.approx(0.9)
    assert a1["position_error"] == pytest.approx(0.05)
    assert a1["k_err_x"] is None                        # true gains are not on the wire
    assert [a["id"] for a in metrics_one["agents"]] == [1]
    # the cells are recomputed from the gossip: both robots' cells, then robot 2's deleted
    cells = [_scene_ids(m) for m in client.messages["/cells"]]
    assert (["cell-1", "cell-2"], []) in cells, cells
    assert cells[-1] == (["cell-1"], ["cell-2"]), cells[-1]
    assert _scene_ids(client.messages["/uncertainty"][-1]) == (["uncertainty-1"],
                                                              ["uncertainty-2"])
    assert _scene_ids(client.messages["/robots"][-1]) == (["robot-1"], ["robot-2"])
    assert _scene_ids(client.messages["/workspace"][-1]) == (["workspace"], [])
    frames = sorted(png.glob("frame-*.png"))
    assert len(frames) >= 5, frames
    assert all(f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in frames)
    assert "Foxglove WebSocket on ws://127.0.0.1:" in out


def test_fleet_with_view_serves_the_running_fleet(tmp_path):
    """``simworld fleet turtlebot-2 --view PORT``: the viewer is one more child, connected to
    the world; it serves both robots' cells while the fleet runs and exits 0 with the others."""
    from simworld.cli import main

    ws_port = free_ports(1)[0]
    out = tmp_path / "fleet"
    seen: dict[str, list[bytes]] = {}

    def watch() -> None:
        try:
            c = FoxgloveClient(ws_port, timeout=150)
        except OSError:
            return
        try:
            end = time.monotonic() + 150
            while time.monotonic() < end:
                try:
                    c.collect(0.5)
                except ConnectionError:
                    break
                seen.update(c.messages)
                metrics = c.messages.get("/metrics", [])
                last = json.loads(metrics[-1]) if metrics else {}
                if len(last.get("agents", ())) == 2 and last["safety"].get("world_t", 0) >= 3 \
                        and last["safety"]["agents_reporting"] == 2:
                    break  # both robots, the world's figures 3 s in and both agents' counters
        finally:
            c.close()

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    code = main(["fleet", "turtlebot-2", "--duration", "6", "--out", str(out), "--no-mcap", "--no-figures",
                 "--quiet", "--view", str(ws_port)])
    t.join(10)
    summary = json.loads((out / "summary.json").read_text())
    exits = {e["name"]: e for e in summary["fleet"]["exits"]}
    assert exits["viewer"]["code"] == 0 and not exits["viewer"]["hung"], exits
    assert code == 0, exits
    assert "/cells" in seen and "/metrics" in seen, seen.keys()
    last = json.loads(seen["/metrics"][-1])
    assert [a["id"] for a in last["agents"]] == [1, 2], last
    assert np.isfinite([a["position_error"] for a in last["agents"]]).all()
    # the world's running safety figures, as far as the run had gone: the summary's minimum
    # distance is at most the view's, its contacts at least the view's
    shown, final = last["safety"], summary["safety"]
    assert shown["agents_reporting"] == 2 and shown["braked_steps"] >= 0, shown
    assert 3.0 <= shown["world_t"] <= 6.0 + 1e-9, shown
    assert final["min_true_distance_m"] <= shown["min_true_distance_m"], (shown, final)
    assert shown["contacts"] <= final["contacts"], (shown, final)
    assert shown["contact_distance_m"] == final["contact_distance_m"]
    print(f"view at world t {shown['world_t']:.2f} s: {shown}; summary: {final}")
    log = (out / "logs" / "viewer.log").read_text()
    assert "Foxglove WebSocket" in log, log
