"""Command line entry point of ``deploy`` (docs/deploy.md).

    deploy check INVENTORY [--laptops]         validate, print the fleet; --laptops: check each
                                               laptop's prerequisites over ssh
    deploy check --laptop [--device DEV]       this laptop's prerequisites (compiler, headers, serial)
    deploy certs INVENTORY [--out DIR]         fleet CA and certificates (kept when still valid)
    deploy render INVENTORY --out DIR          one bundle per robot and router
    deploy push INVENTORY --bundles DIR        copy and install over ssh (--dry-run prints)
    deploy status INVENTORY [--live]           services of every laptop; --live: the fleet's own view
    deploy stop INVENTORY                      stop every robot now, in parallel
    deploy router --config FILE                run a Zenoh router (the swarm-router unit)
    deploy kobuki-stop --device DEV            zero command to a Kobuki (the bridge unit's stop hook)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _ids(text: str | None) -> list[int] | None:
    if not text:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--robots: {text!r} is not a list of ids like 1,2,5") from None

EXAMPLES = """examples:
  deploy check deploy/examples/inventory.toml               # validate a fleet inventory
  deploy check --laptop --device /dev/kobuki                # this laptop's prerequisites
  deploy render deploy/examples/inventory.toml --out out/bundles
  deploy push deploy/examples/inventory.toml --bundles out/bundles --dry-run
  deploy stop deploy/examples/inventory.toml                # every robot stops now

docs/deploy.md walks through it."""


def build_parser() -> argparse.ArgumentParser:
    """Parser of the ``deploy`` command and its subcommands."""
    from swarm.version import version_text

    p = argparse.ArgumentParser(prog="deploy", description="Deployment to robot laptops: "
                                "inventory, per-robot bundles, certificates, push, status, stop.",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=EXAMPLES)
    p.add_argument("--version", action="version", version=version_text("deploy"))
    sub = p.add_subparsers(dest="command")

    c = sub.add_parser("check", help="validate an inventory and print the fleet, or check a "
                       "laptop's prerequisites (C compiler, Python headers, serial access)")
    c.add_argument("inventory", type=Path, nargs="?")
    c.add_argument("--laptops", action="store_true", help="also run `deploy check --laptop` on "
                   "every robot laptop over ssh")
    c.add_argument("--robots", type=_ids, default=None, help="with --laptops: only these ids")
    c.add_argument("--laptop", action="store_true", help="check this machine as a robot laptop "
                   "(no inventory)")
    c.add_argument("--device", default=None, help="with --laptop: the Kobuki's serial device "
                   "(omit for a ROS 2 robot)")
    c.add_argument("--user", default=None, help="with --laptop: the service user (default: "
                   "the current user)")
    c.add_argument("--dry-run", action="store_true", help="with --laptops: print the commands")

    c = sub.add_parser("certs", help="make the fleet CA and one certificate per robot, router "
                       "and the operator (valid ones are kept)")
    c.add_argument("inventory", type=Path)
    c.add_argument("--out", type=Path, default=None,
                   help="certificate folder (default: certs-FLEET beside the inventory)")

    c = sub.add_parser("render", help="render one bundle per robot (and router)")
    c.add_argument("inventory", type=Path)
    c.add_argument("--out", type=Path, required=True, help="output folder of the bundles")
    c.add_argument("--certs", type=Path, default=None,
                   help="certificate folder (default: certs-FLEET beside the inventory; made "
                   "when missing)")
    c.add_argument("--in-place", action="store_true",
                   help="point every path at the bundle folder itself instead of "
                   "install.config_dir (to run a bundle where it was rendered)")

    c = sub.add_parser("push", help="copy the bundles to the laptops and install them")
    c.add_argument("inventory", type=Path)
    c.add_argument("--bundles", type=Path, required=True, help="folder given to deploy render")
    c.add_argument("--robots", type=_ids, default=None, help="only these ids, e.g. 1,3")
    c.add_argument("--start", action="store_true", help="(re)start the services after install")
    c.add_argument("--dry-run", action="store_true", help="print every command, run none")

    c = sub.add_parser("status", help="state of every laptop's services")
    c.add_argument("inventory", type=Path)
    c.add_argument("--robots", type=_ids, default=None)
    c.add_argument("--live", action="store_true", help="also join the fleet read-only (operator "
                   "certificate) and show liveliness and status counters")
    c.add_argument("--certs", type=Path, default=None, help="certificate folder (for --live)")
    c.add_argument("--seconds", type=float, default=3.0, help="how long --live listens")
    c.add_argument("--dry-run", action="store_true", help="print the commands, run none")

    c = sub.add_parser("stop", help="stop every robot now (bridge first, then agent)")
    c.add_argument("inventory", type=Path)
    c.add_argument("--robots", type=_ids, default=None)
    c.add_argument("--disable", action="store_true", help="also keep them off at the next boot")
    c.add_argument("--routers", action="store_true", help="stop the routers too")
    c.add_argument("--dry-run", action="store_true", help="print the commands, run none")

    c = sub.add_parser("router", help="run a Zenoh router with a rendered router.json5")
    c.add_argument("--config", type=Path, required=True)

    c = sub.add_parser("kobuki-stop", help="send a zero velocity command to a Kobuki")
    c.add_argument("--device", default="/dev/kobuki")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from .inventory import InventoryError

    try:
        return _COMMANDS[args.command](args)
    except InventoryError as exc:
        print(f"deploy {args.command}: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        print(f"deploy {args.command}: {exc}", file=sys.stderr)
        return 2


def _check(args) -> int:
    import tomli_w

    from .inventory import load_inventory
    from .render import _check_scenario, scenario_data

    if args.laptop:
        return _check_laptop(args)
    if args.inventory is None:
        print("deploy check: give an INVENTORY, or --laptop to check this machine", file=sys.stderr)
        return 2
    inv = load_inventory(args.inventory)
    scen, extras = scenario_data(inv)
    _check_scenario(tomli_w.dumps(scen), extras)
    print(f"fleet {inv.fleet}: {len(inv.robots)} robots, {len(inv.routers)} routers, "
          f"security {inv.zenoh.security}, mode {inv.zenoh.mode}")
    for r in inv.robots:
        print(f"  robot {r.id}: {r.host} ({r.address}, {r.interface}), {r.backend}")
    for router in inv.routers:
        print(f"  router {router.name}: {router.host} ({router.address}:{router.port})")
    if not args.laptops:
        return 0
    from .remote import DryRun, Runner, check_laptops

    runner = DryRun() if args.dry_run else Runner(timeout_s=30)
    results = check_laptops(inv, runner, robots=args.robots)
    return 0 if args.dry_run else _report(results, "prerequisites met")


def _check_laptop(args) -> int:
    import getpass

    from .prereqs import laptop_checks

    user = args.user or getpass.getuser()
    checks = laptop_checks(args.device, user)
    for c in checks:
        print(c.line())
    failed = [c.name for c in checks if not c.ok]
    print("laptop prerequisites: " + ("all met" if not failed else "missing " + ", ".join(failed)))
    return 1 if failed else 0


def _certs(args) -> int:
    from .certs import ensure_certs
    from .inventory import load_inventory
    from .render import default_certs_dir

    inv = load_inventory(args.inventory)
    cs = ensure_certs(inv, args.out or default_certs_dir(inv))
    print(f"{cs.folder}: issued {', '.join(cs.issued) or 'nothing'}; "
          f"kept {', '.join(cs.kept) or 'nothing'}")
    return 0


def _render(args) -> int:
    from .inventory import load_inventory
    from .render import render

    inv = load_inventory(args.inventory)
    res = render(inv, args.out, args.certs, in_place=args.in_place)
    for b in res.bundles:
        print(f"{b.kind} {b.name} -> {b.path} ({len(b.files)} files, host {b.host})")
    if res.certs is not None:
        print(f"certificates {res.certs.folder}: issued {', '.join(res.certs.issued) or 'none'}")
    else:
        print("WARNING: security = \"none\": plain TCP, no authentication, no access control")
    print(f"rendered {len(res.bundles)} bundles in {res.seconds:.2f} s")
    return 0


def _report(results, verb: str) -> int:
    bad = 0
    for r in results:
        print(f"{r.target.label} ({r.target.host}): {r.output or verb}")
        bad += not r.ok
    return 1 if bad else 0


def _push(args) -> int:
    from .inventory import load_inventory
    from .remote import DryRun, Runner, push

    inv = load_inventory(args.inventory)
    runner = DryRun() if args.dry_run else Runner()
    results = push(inv, args.bundles, runner, start=args.start, robots=args.robots)
    return 0 if args.dry_run else _report(results, "pushed")


def _status(args) -> int:
    from .inventory import load_inventory
    from .remote import DryRun, Runner, status

    inv = load_inventory(args.inventory)
    runner = DryRun() if args.dry_run else Runner(timeout_s=15)
    rc = 0
    results = status(inv, runner, robots=args.robots)
    if not args.dry_run:
        rc = _report(results, "")
    if args.live and not args.dry_run:
        from .render import default_certs_dir
        from .services import watch

        folder = Path(args.certs or default_certs_dir(inv))
        views, peers = watch(inv, str(folder / "ca.crt"), str(folder / "operator.crt"),
                             str(folder / "operator.key"), args.seconds)
        print(f"live: reached {peers} peers in {args.seconds:g} s")
        for rid, v in views.items():
            agent = v.status.get("agent", {})
            figures = ", ".join(f"{k}={agent[k]}" for k in (
                "steps", "neighbours", "accepted_state", "rejected", "duplicate_id")
                if k in agent)
            print(f"  robot {rid}: agent {'up' if v.agent_alive else 'DOWN'}, drive "
                  f"{'up' if v.drive_alive else 'DOWN'}" + (f"; {figures}" if figures else ""))
            rc |= 0 if (v.agent_alive and v.drive_alive) else 1
    return rc


def _stop(args) -> int:
    from .inventory import load_inventory
    from .remote import DryRun, Runner, stop

    inv = load_inventory(args.inventory)
    runner = DryRun() if args.dry_run else Runner(timeout_s=20)
    results = stop(inv, runner, robots=args.robots, disable=args.disable, routers=args.routers)
    return 0 if args.dry_run else _report(results, "stopped")


def _router(args) -> int:
    from .services import run_router

    return run_router(args.config)


def _kobuki_stop(args) -> int:
    from .services import kobuki_stop

    try:
        return kobuki_stop(args.device)
    except OSError as exc:
        print(f"deploy kobuki-stop: {args.device}: {exc}", file=sys.stderr)
        return 1


_COMMANDS = {"check": _check, "certs": _certs, "render": _render, "push": _push,
             "status": _status, "stop": _stop, "router": _router, "kobuki-stop": _kobuki_stop}
