"""Command line entry point of ``swarm``: the robot's agent, the demo and the live view."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

EXAMPLES = """examples:
  swarm demo                          # paper-15 as 15 agent processes over Zenoh (about 2 min)
  swarm demo --lockstep               # the same in one deterministic process, faster
  swarm demo --lockstep --sensing ideal --estimator hnn   # the paper's own setting
  swarm demo --scenario turtlebot-2 --duration 20
  swarm cells --agents 15             # draw the GPVD cells of a random fleet
  swarm agent --config agent.toml     # one robot's agent (docs/protocol.md)
  swarm host --config a.toml --config b.toml   # several simulated agents, one process

bundled scenarios: {bundled}
The first run compiles the numeric kernels (a minute or more, once; a progress line says so)."""


def build_parser() -> argparse.ArgumentParser:
    """Parser of the ``swarm`` command and its subcommands."""
    from swarm.config import DEFAULT_ESTIMATOR, ESTIMATOR_NAMES
    from swarm.mission.scenario import bundled_scenarios
    from swarm.mission.sensing import SENSING_PRESETS
    from swarm.version import version_text

    bundled = ", ".join(bundled_scenarios())
    parser = argparse.ArgumentParser(
        prog="swarm", description="Decentralised coverage agent: guaranteed power Voronoi cells, "
        "Hopfield-network gain estimation, point-offset control.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXAMPLES.format(bundled=bundled))
    parser.add_argument("--version", action="version", version=version_text("swarm"))
    sub = parser.add_subparsers(dest="command")
    demo = sub.add_parser("demo", help="run the paper's 15-robot fleet as one process per "
                          "robot over Zenoh on loopback, and write its summary, figures and "
                          "replay")
    demo.add_argument("--scenario", default="paper-15",
                      help=f"bundled scenario name ({bundled}) or TOML path (default paper-15)")
    demo.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATOR_NAMES,
                      help=f"gain estimator (default {DEFAULT_ESTIMATOR}; hnn: the paper's)")
    demo.add_argument("--sensing", default=None, choices=SENSING_PRESETS,
                      help="drive and sensor model, overriding the scenario's [sensing] table "
                      "(paper-15's is kobuki; ideal: the paper's)")
    demo.add_argument("--duration", type=float, default=None,
                      help="simulated seconds (default: the scenario's)")
    demo.add_argument("--out", type=Path, default=Path("out/demo"),
                      help="output folder (default out/demo)")
    demo.add_argument("--lockstep", action="store_true",
                      help="simulate in one process, deterministic and faster than real time, "
                      "instead of the fleet of processes")
    agent = sub.add_parser("agent", help="run one robot's agent process over Zenoh "
                           "(docs/protocol.md)")
    agent.add_argument("--id", type=int, default=None, help="robot id (overrides the config's)")
    agent.add_argument("--config", type=Path, required=True, help="agent config TOML")
    agent.add_argument("--gossip", default=None, choices=("all", "local"),
                       help="what the agent hears (overrides the config's gossip; docs/fleet.md, "
                       "Local gossip)")
    agent.add_argument("--log-level", default="info",
                       choices=("debug", "info", "warning", "error"))
    host = sub.add_parser("host", help="run several robots' agents in one process on one "
                          "Zenoh session, for big simulated fleets (docs/fleet.md, Many agents "
                          "per process); robots run swarm agent")
    host.add_argument("--config", type=Path, action="append", required=True,
                      help="one agent's config TOML (repeatable: one per agent; the same "
                      "fleet, [zenoh], start and time scale)")
    host.add_argument("--gossip", default=None, choices=("all", "local"),
                      help="what the agents hear (overrides the configs' gossip)")
    host.add_argument("--cpu-report", type=Path, default=None,
                      help="write the host thread's CPU per agent-step by phase to this JSON "
                      "file at the end (docs/fleet.md, Many agents per process, measured)")
    host.add_argument("--profile", type=Path, default=None,
                      help="dump a cProfile of the host's periods to this file at the end "
                      "(a tool: it slows the host down)")
    host.add_argument("--log-level", default="info",
                      choices=("debug", "info", "warning", "error"))
    view = sub.add_parser("view", help="watch a running fleet: a read-only Zenoh peer that "
                          "serves a Foxglove WebSocket and can write PNG frames (docs/fleet.md)")
    view.add_argument("--fleet", required=True, help="fleet name (key namespace)")
    view.add_argument("--scenario", required=True,
                      help=f"the fleet's scenario, bundled name ({bundled}) or TOML path (for the "
                      "workspace)")
    view.add_argument("--connect", action="append", default=[],
                      help="Zenoh endpoint of a fleet process (repeatable), e.g. "
                      "tcp/127.0.0.1:7500")
    view.add_argument("--listen", action="append", default=[],
                      help="Zenoh listen endpoint (repeatable; default none)")
    view.add_argument("--zenoh-config", default=None,
                      help="Zenoh JSON5 config instead (e.g. the operator's, deploy/)")
    view.add_argument("--host", default="127.0.0.1",
                      help="address the WebSocket server binds (default 127.0.0.1)")
    view.add_argument("--port", type=int, default=8765,
                      help="Foxglove WebSocket port (default 8765; 0 picks a free one)")
    view.add_argument("--no-server", action="store_true", help="no WebSocket server")
    view.add_argument("--png-dir", type=Path, default=None,
                      help="also write frame-NNNNNN.png here")
    view.add_argument("--every", type=float, default=2.0,
                      help="seconds between PNG frames (default 2; one takes about 0.4 s of "
                      "CPU)")
    view.add_argument("--hz", type=float, default=4.0,
                      help="frames per second computed and served (default 4)")
    view.add_argument("--duration", type=float, default=None,
                      help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    view.add_argument("--ros2", action="store_true",
                      help="also publish RViz markers (<prefix>/markers) and a PoseStamped per "
                      "robot (<prefix>/r<id>/pose) over ROS 2 (the ros2 extra; docs/bridge.md)")
    view.add_argument("--ros2-frame", default="map", help="their frame (default map)")
    view.add_argument("--ros2-prefix", default="swarm", help="topic prefix (default swarm)")
    view.add_argument("--ros2-domain-id", type=int, default=None,
                      help="ROS domain id (default: ROS_DOMAIN_ID)")
    view.add_argument("--ros2-rviz", type=Path, default=None,
                      help="write an RViz 2 config for this fleet, frame and prefix here")
    view.add_argument("--log-level", default="info",
                      choices=("debug", "info", "warning", "error"))
    cells = sub.add_parser("cells", help="compute and draw the GPVD cells of a random fleet")
    cells.add_argument("--agents", type=int, default=15, help="number of robots (default 15)")
    cells.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    cells.add_argument("--size", type=float, default=10.0, help="workspace side, m (default 10)")
    cells.add_argument("--out", type=Path, default=Path("out/cells"),
                       help="output folder (default out/cells)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the chosen subcommand; print the help when there is none."""
    words = sys.argv[1:] if argv is None else list(argv)
    if words[:1] == ["demo"] and not {"-h", "--help"} & set(words):
        from simworld.cli import start_compile_progress  # before the heavy imports

        start_compile_progress(["run" if "--lockstep" in words else "fleet"])  # simworld stops it
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "demo":
        return _demo(args)
    if args.command == "cells":
        from swarm.compile_progress import start_progress
        from swarm.kernel_cache import numba_cache_dir

        compiling = start_progress("swarm cells", numba_cache_dir())
        compiling.loaded()
        try:
            return _cells(args)
        finally:
            compiling.stop()
    if args.command == "agent":
        return _agent(args)
    if args.command == "host":
        return _agent(args)
    if args.command == "view":
        return _view(args)
    parser.print_help()
    return 0


def _demo(args) -> int:
    """The main job: a bundled scenario as a fleet of processes (or, with --lockstep, in the
    deterministic lockstep world), with all its outputs."""
    from simworld.cli import main as simworld_main

    argv = ["run" if args.lockstep else "fleet", args.scenario, "--estimator", args.estimator,
            "--out", str(args.out)]
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    if args.sensing is not None:
        argv += ["--sensing", args.sensing]
    return simworld_main(argv)


def _agent(args) -> int:
    """One agent process (``swarm agent``), or several agents in one (``swarm host``), until
    SIGINT/SIGTERM; 2 for a broken configuration."""
    import logging

    from swarm import kernels

    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    kernels.prepare_aot()  # before any kernel module: the ahead-of-time build, without numba

    from dataclasses import replace

    from swarm.config import ConfigError, load_agent_config

    hosted = args.command == "host"
    try:
        paths = args.config if hosted else [args.config]
        cfgs = [load_agent_config(p, None if hosted else args.id) for p in paths]
        if args.gossip is not None:
            cfgs = [replace(c, gossip=args.gossip) for c in cfgs]
        if hosted:
            from swarm.host import run_host

            return run_host(cfgs, args.cpu_report, args.profile)
        from swarm.runtime import run_agent

        return run_agent(cfgs[0])
    except (ConfigError, FileNotFoundError) as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a bad scenario or Zenoh setting named in the message
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 2


def _view(args) -> int:
    """The live view until SIGINT/SIGTERM; 2 for bad arguments."""
    import logging

    from simworld.outputs.live import ViewOptions, run_view
    from swarm.mission.scenario import load_scenario
    from swarm.transport import ZenohSettings

    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        sc = load_scenario(args.scenario)
        z = ZenohSettings(listen=tuple(args.listen), connect=tuple(args.connect),
                          config_file=args.zenoh_config, lease_ms=1000)
        opts = ViewOptions(fleet=args.fleet, zenoh=z, host=args.host,
                           port=None if args.no_server else args.port, png_dir=args.png_dir,
                           png_every_s=args.every, hz=args.hz, duration_s=args.duration,
                           ros2=args.ros2, ros2_frame=args.ros2_frame,
                           ros2_prefix=args.ros2_prefix, ros2_domain_id=args.ros2_domain_id)
        if args.ros2_rviz is not None:
            from simworld.outputs.ros2_view import rviz_config
            from swarm.mission.build import workspace_of

            v = workspace_of(sc).vertices
            centre = (float(v[:, 0].mean()), float(v[:, 1].mean()))
            args.ros2_rviz.write_text(rviz_config(sc.ids(), args.ros2_frame, args.ros2_prefix,
                                                  centre))
            print(f"swarm view: RViz config in {args.ros2_rviz}", file=sys.stderr)
        if args.ros2:
            from simworld.outputs.ros2_view import ros2_view_available

            ok, why = ros2_view_available()
            if not ok:
                print(f"swarm view: --ros2: {why}", file=sys.stderr)
                return 2
        return run_view(sc, opts)
    except (FileNotFoundError, ValueError) as exc:
        print(f"swarm view: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # foxglove: the port is taken, for instance
        print(f"swarm view: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1


def _cells(args) -> int:
    import numpy as np

    from swarm.geometry import Workspace, gpvd_cells, neutral_region
    from swarm.viz.cells import plot_cells

    if args.agents < 1:
        print("swarm cells: --agents must be >= 1", file=sys.stderr)
        return 2
    if not args.size > 0:
        print("swarm cells: --size must be > 0", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    n, side = args.agents, args.size
    ws = Workspace.rectangle(0.0, 0.0, side, side)
    # Jittered grid, so that uncertainty disks do not overlap (overlapping disks of equal weight
    # empty both cells, which is correct but a dull picture).
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    k = np.arange(n)
    cell_w, cell_h = side / cols, side / rows
    positions = np.column_stack([(k % cols + 0.5) * cell_w, (k // cols + 0.5) * cell_h])
    positions += rng.uniform(-0.3, 0.3, (n, 2)) * [cell_w, cell_h]
    radii = rng.uniform(0.05, 0.2, n) * min(cell_w, cell_h)
    # Robot 1 degraded to half the gain, as in the paper; weights at the steady state of the
    # weight law, w_i = |K_i| + const (Corollary 1).
    gains = np.where(k == 0, 0.5, 1.0)
    weights = np.sqrt(2.0) * gains
    t0 = time.perf_counter()
    cells = gpvd_cells(positions, radii, weights, ws)
    elapsed = time.perf_counter() - t0
    neutral = neutral_region(positions, radii, weights, ws, cells=cells)
    print(f"{n} robots in a {side:g} x {side:g} m workspace (seed {args.seed})")
    print(f"{'robot':>5} {'radius m':>9} {'weight':>7} {'area m2':>9} {'ratio':>7} "
          f"{'neighbours':<}")
    for c, r in zip(cells, radii):
        nb = " ".join(str(j + 1) for j in c.neighbors) or "-"
        print(f"{c.index + 1:>5} {r:9.3f} {c.weight:7.3f} {c.area:9.4f} "
              f"{c.area / ws.area:7.4f} {nb}")
    print(f"neutral region: {neutral.area:.4f} m2 ({neutral.ratio:.4f} of S)")
    print(f"cells computed in {elapsed * 1e3:.1f} ms ({elapsed / n * 1e6:.0f} us per cell, "
          "first call includes compilation)")
    png = plot_cells(args.out / "cells.png", cells, positions, radii, ws,
                     title=f"GPVD of {n} robots (robot 1 degraded)")
    print(f"figure: {png}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
