"""Network-namespace labs for the multi-host tests (shared by test_deploy_netns and
test_multihost_netns).

A ``Lab`` is N "hosts": network namespaces ``<prefix><tag>h1..hN``, each with one veth
(``<prefix><tag>e<k>``) whose peer sits on a Linux bridge in a hub namespace, all on one private
/24; or (``direct=True``, two hosts) the two namespaces joined by one veth pair, no hub.
Optionally the root namespace joins the bridge through one more veth (``root_address``), so
that the test process itself can open a session on the lab's network. The namespaces have no
default route: nothing they send leaves the lab. Every process is started with ``spawn`` (``ip
netns exec`` execs it, so the PID is the program's), ended by PID with ``stop`` and checked with
``leftovers``; ``close`` removes every namespace (the veths and the bridge go with them), also
after a failure.
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_serial = itertools.count()


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``ip ARGS`` (10 s timeout); raises on failure when ``check``."""
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


def netns_usable() -> str | None:
    """None when this machine lets the test make namespaces, else the reason it cannot."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    name = f"swprobe{os.getpid()}"
    try:
        r = ip("netns", "add", name, check=False)
        if r.returncode != 0:
            return f"ip netns add failed: {r.stderr.strip()}"
    finally:
        ip("netns", "del", name, check=False)
    return None


def namespaces() -> set[str]:
    """Names of the network namespaces that exist now."""
    out = ip("netns", "list", check=False).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


class Lab:
    """Namespaces ``h1..hN`` on one private subnet, and the processes started in them.

    prefix: 2-4 letters starting every name (interface names have at most 15 characters);
    net: the first two octets of the lab's /24 (the third is picked from the PID);
    root_host: if given, the root namespace joins the bridge with this host number.
    """

    def __init__(self, hosts: int, prefix: str = "swd", net: str = "10.231",
                 root_host: int | None = None, direct: bool = False) -> None:
        if direct and (hosts != 2 or root_host is not None):
            raise ValueError("a direct veth pair joins exactly two hosts, without the root")
        self.direct = direct
        serial = next(_serial)
        self.tag = f"{os.getpid() % 100000}" + (f"n{serial}" if serial else "")
        self.net = net
        self.subnet = 10 + os.getpid() % 240           # <net>.<subnet>.0/24
        self.hub = f"{prefix}{self.tag}hub"
        self.names = [f"{prefix}{self.tag}h{k}" for k in range(1, hosts + 1)]
        self.ifaces = [f"{prefix}{self.tag}e{k}" for k in range(1, hosts + 1)]
        self.root_host = root_host
        self.root_iface = f"{prefix}{self.tag}r" if root_host is not None else None
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.made: list[str] = []

    def address(self, k: int) -> str:
        return f"{self.net}.{self.subnet}.{k}"

    @property
    def root_address(self) -> str | None:
        return None if self.root_host is None else self.address(self.root_host)

    def __enter__(self) -> Lab:
        if self.direct:
            return self._pair()
        try:
            ip("netns", "add", self.hub)
            self.made.append(self.hub)
            ip("-n", self.hub, "link", "set", "lo", "up")
            ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
            ip("-n", self.hub, "link", "set", "br0", "up")
            for k, (ns, dev) in enumerate(zip(self.names, self.ifaces), start=1):
                ip("netns", "add", ns)
                self.made.append(ns)
                ip("link", "add", dev, "netns", ns, "type", "veth", "peer", "name", f"p{k}",
                   "netns", self.hub)
                self._on_bridge(f"p{k}")
                ip("-n", ns, "link", "set", "lo", "up")
                ip("-n", ns, "addr", "add", f"{self.address(k)}/24", "dev", dev)
                ip("-n", ns, "link", "set", dev, "up")
            if self.root_iface is not None:
                # Made in the root namespace; its peer moves to the hub. Deleting the hub
                # deletes the peer, and with it this end and its route.
                ip("link", "add", self.root_iface, "type", "veth", "peer", "name", "proot",
                   "netns", self.hub)
                self._on_bridge("proot")
                ip("addr", "add", f"{self.root_address}/24", "dev", self.root_iface)
                ip("link", "set", self.root_iface, "up")
        except BaseException:
            self.close()
            raise
        return self

    def _pair(self) -> Lab:
        """The two namespaces and the veth pair between them (``direct``)."""
        try:
            for ns in self.names:
                ip("netns", "add", ns)
                self.made.append(ns)
            ip("link", "add", self.ifaces[0], "netns", self.names[0], "type", "veth", "peer",
               "name", self.ifaces[1], "netns", self.names[1])
            for k, (ns, dev) in enumerate(zip(self.names, self.ifaces), start=1):
                ip("-n", ns, "link", "set", "lo", "up")
                ip("-n", ns, "addr", "add", f"{self.address(k)}/24", "dev", dev)
                ip("-n", ns, "link", "set", dev, "up")
        except BaseException:
            self.close()
            raise
        return self

    def _on_bridge(self, port: str) -> None:
        ip("-n", self.hub, "link", "set", port, "master", "br0")
        ip("-n", self.hub, "link", "set", port, "up")

    def spawn(self, k: int, argv: list[str], log: Path,
              env: dict | None = None) -> subprocess.Popen:
        """Start ``argv`` in host ``k``'s namespace (``ip netns exec`` execs it: same PID)."""
        fh = open(log, "w")
        p = subprocess.Popen(["ip", "netns", "exec", self.names[k - 1], *argv], stdout=fh,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env={**os.environ, **(env or {})}, cwd=str(log.parent))
        fh.close()
        self.procs.append((log.name, p))
        return p

    def stop(self, p: subprocess.Popen, timeout: float = 8.0) -> int:
        """SIGTERM, then SIGKILL; the exit code (negative: killed by a signal)."""
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def leftovers(self) -> list[str]:
        """Processes started here that are still running (each is then killed by its PID)."""
        left = []
        for name, p in self.procs:
            if p.poll() is None:
                left.append(f"{name} (pid {p.pid})")
                p.kill()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    pass
        return left

    def close(self) -> None:
        self.leftovers()
        for ns in reversed(self.made):
            ip("netns", "del", ns, check=False)
        self.made.clear()
        if self.root_iface is not None:   # normally gone with the hub already
            ip("link", "del", self.root_iface, check=False)

    def remaining(self) -> list[str]:
        """Namespaces and interfaces of this lab that still exist (after ``close``: none)."""
        left = sorted(namespaces() & set(self.names + ([] if self.direct else [self.hub])))
        if self.root_iface is not None and ip("link", "show", self.root_iface,
                                              check=False).returncode == 0:
            left.append(self.root_iface)
        return left

    def __exit__(self, *exc) -> None:
        self.close()


def square_scenario(name: str, description: str, side_m: float, seed: int,
                    robots: list[tuple[float, float, float, float]]) -> str:
    """The TOML of a small test scenario: a side_m x side_m square (m), uniform density, 10 Hz,
    the paper's parameters, and one robot per (x m, y m, heading rad, gain) of ``robots``
    (ids 1..n, uncertainty radius 0.08 m)."""
    head = f"""\
name = "{name}"
description = "{description}"
duration_s = 60.0
control_hz = 10.0
seed = {seed}

[workspace]
polygon = [[0.0, 0.0], [{side_m}, 0.0], [{side_m}, {side_m}], [0.0, {side_m}]]

[density]
kind = "uniform"

[params]
k_w = 0.2
kp = [1.0, 1.0]
r_robot = 0.11
l = 0.1
alpha = 3000.0
beta = 1.0
v_max = 0.65
omega_max = 3.141592653589793
physics_hz = 200.0

[localisation]
tau_s = 5.0
spread = 1.0
heading_bound_rad = 0.0
"""
    return head + "".join(f"""
[[robots]]
id = {i}
pose = [{x}, {y}, {h}]
gain = [{g}, {g}]
radius = 0.08
""" for i, (x, y, h, g) in enumerate(robots, start=1))


@contextmanager
def checked_lab(hosts: int, **options) -> Iterator[Lab]:
    """A ``Lab(hosts, **options)`` for a test fixture: the test is skipped where namespaces
    cannot be made; after it, a process still running or a namespace left behind fails it."""
    import pytest

    reason = netns_usable()
    if reason:
        pytest.skip(f"network namespaces unavailable: {reason}")
    with Lab(hosts, **options) as lab:
        yield lab
        left = lab.leftovers()
    assert not lab.remaining(), f"left behind: {lab.remaining()}"
    assert not left, f"processes left running: {left}"
