"""``deploy push``, ``deploy status`` and ``deploy stop``: ssh and rsync to the laptops.

Every remote action is a plain argv list (``ssh ...``, ``rsync ...``) run by a :class:`Runner`;
``DryRun`` prints them instead, so ``--dry-run`` shows exactly what would be done. Hosts are
handled in parallel. ssh runs non-interactively (``BatchMode``, a short connect timeout), so the
laptops need key-based ssh and ``sudo -n`` rights for the install script and ``systemctl``
(docs/deploy.md gives the sudoers line).
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .inventory import Inventory, Robot
from .render import AGENT_UNIT, BRIDGE_UNIT, ROUTER_UNIT

SSH_OPTIONS = ("-o", "BatchMode=yes", "-o", "ConnectTimeout=5", "-o", "ServerAliveInterval=5",
               "-o", "ServerAliveCountMax=2")


@dataclass(frozen=True)
class Target:
    """One machine to act on: a robot laptop or a router server."""

    kind: str        # "robot" or "router"
    name: str        # robot id or router name
    host: str        # ssh target
    units: tuple[str, ...]

    @property
    def label(self) -> str:
        return f"robot {self.name}" if self.kind == "robot" else f"router {self.name}"

    @property
    def bundle(self) -> str:
        return f"{self.kind}-{self.name}"


@dataclass
class Result:
    target: Target
    ok: bool
    output: str = ""


class Runner:
    """Runs commands for real."""

    dry = False

    def __init__(self, timeout_s: float = 120.0) -> None:
        self.timeout_s = timeout_s

    def run(self, argv: list[str]) -> tuple[int, str]:
        try:
            p = subprocess.run(argv, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                               timeout=self.timeout_s)
        except FileNotFoundError as exc:
            return 127, f"{argv[0]}: not found ({exc})"
        except subprocess.TimeoutExpired:
            return 124, f"timed out after {self.timeout_s:g} s"
        return p.returncode, (p.stdout + p.stderr).strip()


class DryRun(Runner):
    """Prints every command instead of running it (and collects them)."""

    dry = True

    def __init__(self, out=None) -> None:
        super().__init__()
        self.out = out or sys.stdout
        self.commands: list[list[str]] = []

    def run(self, argv: list[str]) -> tuple[int, str]:
        self.commands.append(list(argv))
        print(shlex.join(argv), file=self.out)
        return 0, ""


def targets(inv: Inventory, robots: list[int] | None = None, routers: bool = True) -> list[Target]:
    """The robots (all, or the ids given) and, with ``routers``, the routers."""
    chosen = list(inv.robots)
    if robots:
        known = set(inv.ids)
        missing = [r for r in robots if r not in known]
        if missing:
            raise ValueError(f"no robot {', '.join(map(str, missing))} in fleet {inv.fleet!r}")
        chosen = [r for r in inv.robots if r.id in set(robots)]
    out = [Target("robot", str(r.id), r.host, (BRIDGE_UNIT, AGENT_UNIT)) for r in chosen]
    if routers and not robots:
        out += [Target("router", r.name, r.host, (ROUTER_UNIT,)) for r in inv.routers]
    return out


def ssh(host: str, command: str) -> list[str]:
    return ["ssh", *SSH_OPTIONS, host, command]


def _parallel(fn, items, jobs: int) -> list:
    if not items:
        return []
    with ThreadPoolExecutor(max_workers=max(1, min(jobs, len(items)))) as pool:
        return list(pool.map(fn, items))


# ------------------------------------------------------------------------------------------
# push
# ------------------------------------------------------------------------------------------


def push_commands(inv: Inventory, t: Target, bundles: Path, start: bool) -> list[list[str]]:
    """The commands that copy and install one bundle."""
    stage = f"{inv.install.stage_dir.rstrip('/')}/{t.bundle}"
    src = str(Path(bundles) / t.bundle) + "/"
    # an absolute path for sudo (and for a sudoers rule to match): relative means the home
    where = shlex.quote(stage) if stage.startswith("/") else f'"$HOME"/{shlex.quote(stage)}'
    install = f"sudo -n sh {where}/install.sh" + (" --start" if start else "")
    return [
        ssh(t.host, f"mkdir -p {shlex.quote(stage)} && chmod 700 {shlex.quote(stage)}"),
        ["rsync", "-a", "--delete", "--chmod=Du=rwx,Dgo=,Fu=rw,Fgo=", "-e",
         shlex.join(["ssh", *SSH_OPTIONS]), src, f"{t.host}:{stage}/"],
        ssh(t.host, install),
    ]


def push(inv: Inventory, bundles: str | Path, runner: Runner, start: bool = False,
         robots: list[int] | None = None, jobs: int = 8) -> list[Result]:
    """Copy each rendered bundle to its host and run its install script there."""
    bundles = Path(bundles)
    chosen = targets(inv, robots)
    missing = [t.bundle for t in chosen if not (bundles / t.bundle / "bundle.json").is_file()]
    if missing:
        raise FileNotFoundError(f"{bundles}: no rendered bundle for {', '.join(missing)} "
                                "(run deploy render first)")

    def one(t: Target) -> Result:
        for argv in push_commands(inv, t, bundles, start):
            rc, out = runner.run(argv)
            if rc != 0:
                return Result(t, False, f"{shlex.join(argv[:2])}...: exit {rc}: {out}")
        return Result(t, True, "installed" + (" and started" if start else ""))

    if runner.dry:  # keep the printed plan in a readable order
        return [one(t) for t in chosen]
    return _parallel(one, chosen, jobs)


# ------------------------------------------------------------------------------------------
# status and stop
# ------------------------------------------------------------------------------------------


def check_command(inv: Inventory, robot: Robot) -> list[str]:
    """``deploy check --laptop`` on a robot's laptop, as its service user would need (the serial
    device only for the kobuki backend)."""
    argv = [f"{inv.install.bin_dir}/deploy", "check", "--laptop", "--user", inv.install.user]
    if robot.backend == "kobuki":
        argv += ["--device", robot.device]
    return ssh(robot.host, shlex.join(argv))


def check_laptops(inv: Inventory, runner: Runner, robots: list[int] | None = None,
                  jobs: int = 16) -> list[Result]:
    """The prerequisites of every robot laptop (deploy/prereqs.py), one result per laptop."""
    chosen = {t.name for t in targets(inv, robots, routers=False)}
    by_id = [r for r in inv.robots if str(r.id) in chosen]

    def one(r: Robot) -> Result:
        t = Target("robot", str(r.id), r.host, ())
        rc, out = runner.run(check_command(inv, r))
        return Result(t, rc == 0, out)

    return [one(r) for r in by_id] if runner.dry else _parallel(one, by_id, jobs)


def status_command(t: Target) -> list[str]:
    units = " ".join(t.units)
    return ssh(t.host, f"systemctl show --no-pager -p Id,ActiveState,SubState,NRestarts,"
                       f"ActiveEnterTimestamp {units}")


def parse_show(text: str) -> dict[str, dict[str, str]]:
    """``systemctl show`` blocks (``key=value`` lines, blank line between units) by unit Id."""
    units: dict[str, dict[str, str]] = {}
    for block in text.strip().split("\n\n"):
        props = dict(line.split("=", 1) for line in block.splitlines() if "=" in line)
        if "Id" in props:
            units[props["Id"]] = props
    return units


def status(inv: Inventory, runner: Runner, robots: list[int] | None = None,
           jobs: int = 16) -> list[Result]:
    """The state of every robot's (and router's) services, one line per machine."""

    def one(t: Target) -> Result:
        rc, out = runner.run(status_command(t))
        if runner.dry:
            return Result(t, True, "")
        units = parse_show(out) if rc == 0 else {}
        if not units:
            return Result(t, False, f"unreachable or no units (exit {rc}): {out[:200]}")
        parts, ok = [], True
        for u in t.units:
            p = units.get(u, {})
            state = f"{p.get('ActiveState', '?')}/{p.get('SubState', '?')}"
            restarts = p.get("NRestarts", "?")
            ok &= p.get("ActiveState") == "active"
            parts.append(f"{u.removesuffix('.service')}: {state} (restarts {restarts})")
        return Result(t, ok, "; ".join(parts))

    return _parallel(one, targets(inv, robots), jobs) if not runner.dry else \
        [one(t) for t in targets(inv, robots)]


def stop_command(t: Target, disable: bool = False) -> list[str]:
    """Stop the bridge first (the base stops at once), then the agent; ``disable`` also keeps
    them from starting at the next boot. Both stops run even if the first fails."""
    verb = "disable --now" if disable else "stop"
    cmds = [f"sudo -n systemctl {verb} {u}" for u in t.units]
    return ssh(t.host, "; ".join(cmds) + "; " + " && ".join(
        f"! systemctl is-active --quiet {u}" for u in t.units))


def stop(inv: Inventory, runner: Runner, robots: list[int] | None = None,
         disable: bool = False, routers: bool = False, jobs: int = 64) -> list[Result]:
    """Stop every robot now, all in parallel (safety first: no host waits for another)."""
    chosen = [t for t in targets(inv, robots, routers=routers)]

    def one(t: Target) -> Result:
        rc, out = runner.run(stop_command(t, disable))
        return Result(t, rc == 0, "stopped" if rc == 0 else f"NOT STOPPED (exit {rc}): {out[:200]}")

    if runner.dry:
        return [one(t) for t in chosen]
    return _parallel(one, chosen, jobs)
