"""Command line entry point of ``simworld``: simulated runs and their outputs.

``simworld run SCENARIO`` simulates one scenario and writes its outputs; ``simworld compare
SCENARIO`` runs the hnn and base estimators on the same seed; ``simworld report SCENARIO ...
--docs docs/results.md`` regenerates the results section of the docs; ``simworld summary OUT``
prints the summary of a run folder and says when that run was cut short (exit 1). Bad input
exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line (no usage dump), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


EXAMPLES = """examples:
  simworld run paper-15                     # the paper's 15 robots, lockstep (outputs in out/)
  simworld run paper-15 --sensing ideal --estimator hnn   # the paper's own setting
  simworld run turtlebot-2 --duration 10    # a short run of another bundled scenario
  simworld compare paper-15 --sensing ideal # hnn and base estimators on the same seed
  simworld fleet paper-15 --duration 30     # one OS process per robot over Zenoh
  simworld summary out/paper-15             # print a run's summary

bundled scenarios: {bundled}
The first run compiles the numeric kernels (a minute or more, once; a progress line says so)."""


def build_parser() -> argparse.ArgumentParser:
    """Parser of the ``simworld`` command and its subcommands."""
    from swarm.config import DEFAULT_ESTIMATOR
    from swarm.estimation.registry import ESTIMATOR_NAMES  # imports numba: after announce_cold
    from swarm.mission.scenario import bundled_scenarios
    from swarm.mission.sensing import SENSING_PRESETS
    from swarm.version import version_text

    bundled = ", ".join(bundled_scenarios())
    raw = argparse.RawDescriptionHelpFormatter
    parser = _Parser(prog="simworld", description="Simulated world: deterministic lockstep "
                     "fleet simulation and its outputs (summary, time series, figures, MCAP).",
                     formatter_class=raw, epilog=EXAMPLES.format(bundled=bundled))
    parser.add_argument("--version", action="version", version=version_text("simworld"))
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="simulate a scenario and write its outputs",
                         formatter_class=raw, epilog="example: simworld run paper-15 "
                         "--duration 20   # 20 s simulated, outputs in out/paper-15")
    run.add_argument("scenario", help=f"bundled scenario name ({bundled}) or a .toml path")
    run.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATOR_NAMES,
                     help=f"gain estimator (default {DEFAULT_ESTIMATOR}; hnn: the paper's)")
    run.add_argument("--out", type=Path, default=None,
                     help="output folder (default out/<scenario name>)")
    run.add_argument("--gossip", default="all", choices=("all", "local"),
                     help="what each agent hears: the whole fleet, or the robots its locality "
                     "certificate selects (default all; docs/fleet.md, Local gossip)")
    run.add_argument("--range-m", type=float, default=None, metavar="R",
                     help="with --gossip local: a radio of range R m, under the limited-range "
                     "law (docs/fleet.md, Emulated network)")
    _sensing_flag(run)
    _cells_flag(run)
    _common(run)
    cmp_ = sub.add_parser("compare", help="run hnn and base on the same seed, settling side by "
                          "side; with --seeds, every estimator on N seeds per sensing preset",
                          formatter_class=raw, epilog="examples:\n  simworld compare paper-15 "
                          "--sensing ideal   # the paper's comparison\n"
                          "  simworld compare paper-15 --seeds 20 --sensing kobuki --jobs 2")
    cmp_.add_argument("scenario", help=f"bundled scenario name ({bundled}) or a .toml path")
    cmp_.add_argument("--out", type=Path, default=None,
                      help="output folder (default out/compare-<scenario name>)")
    cmp_.add_argument("--seeds", type=int, default=None,
                      help="statistics over this many seeds (seed, seed + 1, ...) per preset")
    cmp_.add_argument("--sensing", action="append", default=None, choices=SENSING_PRESETS,
                      help="without --seeds: the drive and sensor model, overriding the "
                      "scenario's [sensing] table (once); with --seeds: a sensing preset "
                      "(repeatable; default all; ideal is always run, as the reference)")
    cmp_.add_argument("--estimators", default="hnn,base,wls",
                      help="with --seeds: estimators, comma separated (default hnn,base,wls)")
    cmp_.add_argument("--jobs", type=int, default=1, help="with --seeds: runs at a time")
    cmp_.add_argument("--cluster", default=None, metavar="ADDRESS",
                      help="with --seeds: run on the Dask scheduler at ADDRESS (e.g. "
                      "tcp://head:8786) instead of a local pool (docs/experiments.md)")
    cmp_.add_argument("--resume", action="store_true",
                      help="with --seeds: keep the runs already finished in --out "
                      "(OUT/runs/<id>/result.json), run the others")
    cmp_.add_argument("--docs", type=Path, default=None,
                      help="with --seeds: replace this scenario's generated part of the "
                      "'Under realistic sensing' section of this Markdown file (its plot is "
                      "copied to docs/figures/)")
    _common(cmp_)
    rep = sub.add_parser("report", help="compare hnn and base on scenarios and write the "
                         "results section of docs/results.md")
    rep.add_argument("scenarios", nargs="+", help="bundled scenario names or .toml paths")
    rep.add_argument("--docs", type=Path, default=None,
                     help="Markdown file whose generated section is replaced (default: print)")
    rep.add_argument("--out", type=Path, default=None,
                     help="output folder of the runs (default out/report)")
    _sensing_flag(rep)
    _common(rep)
    smy = sub.add_parser("summary", help="print the summary of a run folder (simworld run or "
                         "fleet); exit 1 when the run was cut short or wrote no summary")
    smy.add_argument("out", type=Path, help="the run's output folder (or its summary.json)")
    srv = sub.add_parser("serve", help="the world's physics as a process on the fleet's Zenoh "
                         "network (the simulated robots' drive layer)")
    srv.add_argument("scenario", help="bundled scenario name or a .toml path")
    srv.add_argument("--fleet", required=True, help="fleet name (key namespace)")
    srv.add_argument("--listen", action="append", default=[], help="Zenoh listen endpoint "
                     "(repeatable), e.g. tcp/127.0.0.1:7500")
    srv.add_argument("--connect", action="append", default=[], help="Zenoh connect endpoint "
                     "(repeatable)")
    srv.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file instead")
    srv.add_argument("--lease-ms", type=int, default=1000, help="Zenoh lease, ms (default 1000)")
    srv.add_argument("--start-file", default=None, help="wait for this file to hold the "
                     "wall-clock time of scenario time 0 (fleet launcher)")
    srv.add_argument("--time-scale", type=float, default=1.0,
                     help="scenario seconds per wall second (default 1)")
    srv.add_argument("--duration", type=float, default=None,
                     help="record and move the robots for this long, s (default: until stopped)")
    srv.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATOR_NAMES,
                     help="the agents' estimator (for the recording's initial values)")
    srv.add_argument("--out", type=Path, default=None,
                     help="write summary, time series, figures and MCAP here when stopped")
    srv.add_argument("--no-mcap", action="store_true", help="do not write run.mcap")
    srv.add_argument("--no-figures", action="store_true",
                     help="do not draw the PNG figures (summary, time series and MCAP only)")
    srv.add_argument("--drive", default="sim", choices=("sim", "kobuki"),
                     help="sim: the world is every robot's drive layer (default); kobuki: "
                     "every robot's swarm-bridge kobuki drives an emulated Kobuki on a pty of "
                     "this process (a rehearsal; needs --kobuki-dir and a Kobuki sensing preset)")
    srv.add_argument("--kobuki-dir", type=Path, default=None,
                     help="with --drive kobuki: the folder of the ptys' symlinks (kobuki-<id>)")
    flt = sub.add_parser("fleet", help="run a scenario as one OS process per robot plus the "
                         "world, over Zenoh on loopback, with its faults", formatter_class=raw,
                         epilog="example: simworld fleet paper-15 --duration 30 --view")
    flt.add_argument("scenario", help=f"bundled scenario name ({bundled}) or a .toml path")
    flt.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATOR_NAMES,
                     help=f"the agents' gain estimator (default {DEFAULT_ESTIMATOR}; hnn: the "
                     "paper's)")
    flt.add_argument("--out", type=Path, default=None,
                     help="output folder (default out/fleet-<scenario name>)")
    flt.add_argument("--time-scale", type=float, default=1.0,
                     help="scenario seconds per wall second (default 1; below 1 for big fleets)")
    flt.add_argument("--lease-ms", type=int, default=1000, help="Zenoh lease, ms (default 1000)")
    flt.add_argument("--gossip", default="all", choices=("all", "local"),
                     help="what each agent hears: every robot's state, or only the tiles its "
                     "locality certificate needs plus a 1 Hz beacon (default all; docs/fleet.md, "
                     "Local gossip)")
    flt.add_argument("--tile-m", type=float, default=1.0,
                     help="with --gossip local: the side of a spatial tile, m (default 1)")
    flt.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                     help="run the agents K to a process on one Zenoh session each (swarm "
                     "host), for big simulated fleets (default 1, what robots run; docs/fleet.md, "
                     "Many agents per process)")
    flt.add_argument("--view", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                     help="also run the live view (swarm view): a Foxglove WebSocket on PORT "
                     "(default 8765)")
    flt.add_argument("--drive", default="sim", choices=("sim", "kobuki"),
                     help="sim: the world is every robot's drive layer (default); kobuki: a "
                     "rehearsal, every robot's real swarm-bridge kobuki on an emulated Kobuki "
                     "whose wheels the world moves (docs/bridge.md, Rehearse a deployment)")
    host = flt.add_argument_group(
        "one fleet on several hosts (docs/fleet.md): run one launcher per host, all with the "
        "same --fleet, scenario and options")
    host.add_argument("--fleet", default=None, help="fleet name (key namespace; default a "
                      "fresh one; needed on every host of a spread fleet)")
    host.add_argument("--robots", default=None, metavar="LIST",
                      help="only the agents of these robots here, e.g. 1-8 or 1,3,5")
    host.add_argument("--address", default=None, metavar="IP",
                      help="this host's address, on which its processes listen")
    host.add_argument("--world-port", type=int, default=None, metavar="PORT",
                      help="run the world here, listening on IP:PORT (the head host)")
    host.add_argument("--join", default=None, metavar="ENDPOINT",
                      help="no world here: join the world at ENDPOINT, e.g. tcp/10.0.0.1:7500")
    _sensing_flag(flt)
    _cells_flag(flt)
    _common(flt)
    _figures_flag(flt)
    inj = sub.add_parser("inject", help="a hostile peer for fault experiments: floods, NaN "
                         "states or spoofed ids on a fleet's keys")
    inj.add_argument("--fleet", required=True)
    inj.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (repeatable)")
    inj.add_argument("--mode", required=True, choices=("flood", "nan", "spoof", "hostile"))
    inj.add_argument("--robots", required=True, help="the fleet's robot ids, comma separated")
    inj.add_argument("--robot", type=int, default=None, help="target robot (default: random)")
    inj.add_argument("--rate", type=float, default=10000.0, help="messages per second")
    inj.add_argument("--duration", type=float, required=True, help="seconds (wall clock)")
    inj.add_argument("--seed", type=int, default=0)
    inj.add_argument("--identity", choices=("stranger", "member"), default="stranger",
                     help="hostile: claim an id outside the roster, or a member's (default "
                     "stranger)")
    inj.add_argument("--member", type=int, default=None,
                     help="hostile: the member's id (default: the one after --robot)")
    inj.add_argument("--attack-s", type=float, default=2.0,
                     help="hostile: seconds per attack (default 2)")
    inj.add_argument("--attacks", default=None,
                     help="hostile: attacks in order, comma separated (default all)")
    inj.add_argument("--gossip", default="all", choices=("all", "local"),
                     help="the fleet's gossip: with local, publish on the tile and beacon keys "
                     "local agents listen to (default all: the plain state keys)")
    inj.add_argument("--start-file", default=None, metavar="PATH",
                     help="connect now, begin --at s after the wall-clock start in PATH (the "
                     "fleet launcher's start_time file; default: begin at once)")
    inj.add_argument("--at", type=float, default=0.0, metavar="S",
                     help="with --start-file: wall seconds after the start (default 0)")
    inj.add_argument("--tile-m", type=float, default=1.0,
                     help="with --gossip local: the fleet's tile side, m (default 1)")
    exp = sub.add_parser("experiments", help="run a fault-injection suite (smoke, full or a "
                         "TOML path) and write results.json and report.md")
    exp.add_argument("suite", help="bundled suite name (smoke, full) or a suite .toml path")
    exp.add_argument("--out", type=Path, default=None,
                     help="output folder (default out/experiments-<suite name>)")
    exp.add_argument("--seeds", type=int, default=None,
                     help="seeds per case (default: the suite's seeds)")
    exp.add_argument("--gossip", default=None, choices=("all", "local"),
                     help="the fleets' gossip, over the suite's `gossip` (default: the suite's, "
                     "else all)")
    exp.add_argument("--jobs", type=int, default=1,
                     help="runs at a time (default 1: sequential)")
    exp.add_argument("--cluster", default=None, metavar="ADDRESS",
                     help="run on the Dask distributed scheduler at ADDRESS (tcp://host:8786; "
                     "needs the [cluster] extra) instead of the local pool")
    exp.add_argument("--report-only", action="store_true",
                     help="rewrite report.md from OUT/results.json without running")
    exp.add_argument("--resume", action="store_true",
                     help="complete OUT/results.json: run the suite's runs that are missing or "
                     "did not complete (e.g. a start-up timeout), then rewrite the report")
    exp.add_argument("--rerun", action="append", default=[], metavar="GLOB",
                     help="with --resume: also run again the runs whose id matches GLOB "
                     "(repeatable; the replaced row is kept under 'previous')")
    exp.add_argument("--docs", type=Path, default=None,
                     help="also write the report (with the command) to this Markdown file")
    _figures_flag(exp)
    return parser


def _cells_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cells", default=None, choices=("geodesic", "clipped"),
                   help="with obstacles: the agents' cells, geodesic (default) or the "
                        "Euclidean cells clipped to the free space (the baseline); overrides "
                        "the scenario's workspace.cells")


def _sensing_flag(p: argparse.ArgumentParser) -> None:
    from swarm.mission.sensing import SENSING_PRESETS

    p.add_argument("--sensing", default=None, choices=SENSING_PRESETS,
                   help="drive and sensor model, overriding the scenario's [sensing] table")


def _figures_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-figures", action="store_true",
                   help="do not draw the PNG figures of each run (they take seconds of CPU "
                   "per run; summary, time series and MCAP are written as usual)")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=None,
                   help="simulated time, s (default: the scenario's duration_s)")
    p.add_argument("--no-mcap", action="store_true", help="do not write run.mcap")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _fmt(v: float | None) -> str:
    return "not settled" if v is None else f"{v:.2f} s"


def _num(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _print_run(result) -> None:
    print_run_summary(result.summary, result.out_dir)


def print_run_summary(s: dict, out) -> None:
    """The few lines a user reads after a lockstep run."""
    st = s["settling_time_s"]
    r1 = s["robot1_ratio_over_others"]
    paper = "" if r1["paper"] is None else f" (paper {r1['paper']:.2f})"
    print(f"{s['scenario']} ({s['estimator']}): {s['sim_time_s']:g} s simulated in "
          f"{_num(s['wall_time_s'], '.1f')} s")
    print(f"settling: position {_fmt(st['position'])}, estimate {_fmt(st['estimate'])}, "
          f"weights {_fmt(st['weights'])}")
    print(f"final cost {_num(s['final_cost'], '.4g')}, neutral region "
          f"{_num(s['neutral_region_ratio'], '.4f')}, agent {r1['agent_id']} / others "
          f"{_num(r1['value'], '.3f')}{paper}")
    if s.get("gossip", "all") != "all":
        print(f"gossip {s['gossip']}: {s.get('uncertified_steps')} uncertified steps"
              + (f", {s['range_cut_steps']} cut at the radio's range"
                 if s.get("range_cut_steps") else ""))
    print(f"outputs: {out}")


def _summary(args) -> int:
    """``simworld summary OUT``: print a run folder's summary; 1 when the run was cut short."""
    from simworld.outputs.report.files import IncompleteRunError, read_summary
    from simworld.outputs.report.summary import summary_gaps

    try:
        s = read_summary(args.out)
    except IncompleteRunError as exc:
        print(f"simworld summary: {exc}", file=sys.stderr)
        return 1
    folder = args.out.parent if args.out.is_file() else args.out
    gaps = summary_gaps(s)
    try:
        if isinstance(s.get("fleet"), dict):
            print_fleet_summary(s, folder)
        else:
            print_run_summary(s, folder)
    except (KeyError, TypeError, ValueError):  # a summary too incomplete to print
        pass
    if gaps:
        print(f"simworld summary: {folder}: the run was cut short: " + "; ".join(gaps),
              file=sys.stderr)
        return 1
    return 0


def _serve(args) -> int:
    import logging

    from simworld import run as runs
    from simworld.process.server import ServeOptions, serve
    from swarm.transport import ZenohSettings

    logging.basicConfig(level="INFO", format="%(asctime)s %(name)s %(levelname)s %(message)s")
    sc = runs.load(args.scenario)
    if not (args.time_scale > 0):
        raise runs.RunError(f"--time-scale must be > 0, got {args.time_scale:g}")
    try:
        z = ZenohSettings(listen=tuple(args.listen), connect=tuple(args.connect),
                          config_file=args.zenoh_config, lease_ms=args.lease_ms)
    except ValueError as exc:
        raise runs.RunError(str(exc)) from None
    runs.check_request(args.estimator, args.duration)
    opts = ServeOptions(fleet=args.fleet, zenoh=z, start_file=args.start_file,
                        time_scale=args.time_scale, duration_s=args.duration,
                        out_dir=args.out, estimator=args.estimator, mcap=not args.no_mcap,
                        figures=not args.no_figures, drive=args.drive, kobuki_dir=args.kobuki_dir)
    if args.drive == "kobuki" and (args.kobuki_dir is None or sc.sensing.is_ideal):
        raise runs.RunError("--drive kobuki needs --kobuki-dir and a scenario with a Kobuki "
                            "[sensing] preset (kobuki or kobuki-harsh)")
    return serve(sc, opts)


def _inject(args) -> int:
    from simworld import run as runs
    from simworld.fleet.inject import Begin, hostile_options, run_injector
    from swarm.transport import ZenohSettings

    try:
        robots = [int(x) for x in args.robots.split(",") if x]
        z = ZenohSettings(connect=tuple(args.connect))
        options = hostile_options(args) if args.mode == "hostile" else None
        if not (math.isfinite(args.at) and args.at >= 0):
            raise ValueError(f"--at: must be a finite number >= 0, got {args.at!r}")
        begin = None if args.start_file is None else Begin(args.start_file, args.at)
        out = run_injector(args.fleet, robots, args.robot, args.mode, args.rate, args.duration,
                           z, args.seed, options, gossip=args.gossip, tile_m=args.tile_m,
                           begin=begin)
    except ValueError as exc:
        raise runs.RunError(str(exc)) from None
    print(f"sent {out['sent']} {out['mode']} messages in {out['elapsed_s']:.2f} s "
          f"({out['rate']:.0f} per second)")
    return 0


def _compare_seeds(args, progress: bool) -> int:
    """``simworld compare SCENARIO --seeds N``: the campaign of ``simworld.sensing_compare`` on
    the executor; the printed table, table.md, the plot and the docs section are made from its
    results.csv. Exit 1 when a run failed."""
    from simworld import run as runs
    from simworld import sensing_compare as sc_cmp
    from simworld.experiments.executor import ClusterError

    sc = runs.load(args.scenario)
    estimators = tuple(e for e in args.estimators.split(",") if e)
    for est in estimators:
        runs.check_request(est, args.duration)
    if args.seeds < 1 or args.jobs < 1:
        raise runs.RunError("--seeds and --jobs must be >= 1")
    presets = tuple(args.sensing or sc_cmp.DEFAULT_PRESETS)
    command = (f"simworld compare {args.scenario} --seeds {args.seeds}"
               + "".join(f" --sensing {p}" for p in presets)
               + f" --estimators {','.join(estimators)}"
               + (f" --duration {args.duration:g}" if args.duration else ""))

    def say(k: int, total: int, run, res: dict) -> None:
        if progress:
            what = f"error: {res['error']}" if res.get("error") else f"{res['wall_s']:.1f} s"
            print(f"[{k}/{total}] {run.preset} {run.estimator} seed {run.seed}: {what}",
                  file=sys.stderr, flush=True)

    out = Path(args.out or runs.DEFAULT_OUT / f"compare-{sc.name}-seeds").resolve()
    try:
        rows = sc_cmp.run_all(args.scenario, range(sc.seed, sc.seed + args.seeds), presets,
                              estimators, args.duration, args.jobs, say, out=out,
                              cluster=args.cluster, resume=args.resume)
    except ClusterError as exc:
        raise runs.RunError(str(exc)) from None
    files = sc_cmp.write(rows, out, sc.name, command)
    lines = sc_cmp.summarise(rows)
    print(sc_cmp.table(lines))
    for what, value, ok in sc_cmp.verdicts(lines):
        print(f"{what}: {value} ({'met' if ok else 'not met'})")
    print("outputs: " + ", ".join(str(p) for p in files.values()))
    bad = sc_cmp.failed(rows)
    for r in bad:
        print(f"FAILED {r['run_id']}: {r['error']}", file=sys.stderr)
    if args.docs is not None and not bad:
        import shutil

        figures = args.docs.parent / "figures"
        figures.mkdir(parents=True, exist_ok=True)
        plot = figures / f"sensing-errors-{sc.name}.png"
        shutil.copyfile(files["plot"], plot)
        section = sc_cmp.doc_section(sc.name, command + f" --docs {args.docs}", lines,
                                     f"figures/{plot.name}")
        args.docs.write_text(sc_cmp.splice(args.docs.read_text(), sc.name, section))
        print(f"updated {args.docs}")
    elif args.docs is not None:
        print(f"{args.docs} left as it was: {len(bad)} runs failed (--resume runs them again)",
              file=sys.stderr)
    return 1 if bad else 0


def _fleet(args, progress: bool) -> int:
    from simworld import run as runs
    from simworld.fleet.launcher import Fleet, FleetError
    from simworld.outputs.report.summary import summary_gaps

    sc = runs.load(args.scenario)
    runs.check_request(args.estimator, args.duration)
    if not (args.time_scale > 0):
        raise runs.RunError(f"--time-scale must be > 0, got {args.time_scale:g}")
    cells = args.cells if args.cells != sc.cells else None
    out = args.out or runs.DEFAULT_OUT / f"fleet-{runs.with_cells(sc, cells).name}"
    ref = args.scenario
    sensing = args.sensing
    if args.drive == "kobuki":
        if sensing == "ideal":
            raise runs.RunError("--drive kobuki: the emulated bases are Kobukis; use --sensing "
                                "kobuki or kobuki-harsh")
        if sensing is None and sc.sensing.is_ideal:
            sensing = "kobuki"  # the base under a real bridge has encoders and a gyro
            print("fleet: --drive kobuki: the scenario's sensing is ideal; using the kobuki "
                  "preset", file=sys.stderr, flush=True)
    if sensing is not None or cells is not None:  # every process reads the scenario copy
        sc = runs.with_cells(runs.with_sensing(sc, sensing), cells)
        ref = str(runs.scenario_with_sensing(args.scenario, sensing, out / "config", cells))
    part = _host_part(args, sc)
    try:
        fleet = Fleet(sc, ref, out, estimator=args.estimator, duration_s=args.duration,
                      time_scale=args.time_scale, lease_ms=args.lease_ms,
                      mcap=not args.no_mcap, figures=not args.no_figures,
                      progress=FleetProgress(sc) if progress else None,
                      say=lambda text: print(f"fleet: {text}", file=sys.stderr, flush=True),
                      view_port=args.view, part=part, fleet_name=args.fleet,
                      drive=args.drive, gossip=args.gossip, tile_m=args.tile_m,
                      agents_per_process=args.agents_per_process)
        s = fleet.run()
    except FleetError as exc:
        print(f"simworld fleet: error: {exc}", file=sys.stderr)
        return 1
    if not fleet.runs_world:
        print(f"{sc.name}: robots {','.join(map(str, s['robots']))} on {s['address']} (the world "
              f"at {s['world']}): {s['processes']} processes, crashes {s['crashes']}; "
              f"{out / 'part.json'}")
        return 0 if s["crashes"] == 0 else 1
    print_fleet_summary(s, out)
    gaps = summary_gaps(s)
    if gaps:
        print(f"simworld fleet: the run was cut short: {'; '.join(gaps)}", file=sys.stderr)
    return 0 if s["fleet"]["crashes"] == 0 and not gaps else 1


def _host_part(args, sc):
    """The ``HostPart`` of ``simworld fleet``'s host options, or None for a one-host fleet."""
    from simworld import run as runs
    from simworld.fleet.launcher import HostPart, parse_robots
    from swarm.keys import check_fleet

    if args.fleet is not None:
        try:
            check_fleet(args.fleet)
        except ValueError as exc:
            raise runs.RunError(f"--{exc}") from None
    given = [f for f, v in (("--robots", args.robots), ("--address", args.address),
                            ("--world-port", args.world_port), ("--join", args.join)) if v]
    if not given:
        return None
    if args.fleet is None or args.address is None:
        raise runs.RunError(f"{given[0]}: a fleet on several hosts needs --fleet NAME and "
                            "--address IP on every host")
    if (args.world_port is None) == (args.join is None):
        raise runs.RunError("give --world-port PORT on the world's host, or --join ENDPOINT on "
                            "the others (one of them)")
    if args.world_port is not None and not 0 < args.world_port < 65536:
        raise runs.RunError(f"--world-port: {args.world_port} is not a port")
    try:
        robots = parse_robots(args.robots) if args.robots else tuple(int(i) for i in sc.ids())
        return HostPart(robots, args.address, args.world_port, args.join)
    except ValueError as exc:
        raise runs.RunError(str(exc)) from None


class FleetProgress:
    """A status line every ``every_s`` of scenario time: agents alive, the largest distance to
    a centroid, and the gain estimate of the first robot (the paper's degraded one)."""

    def __init__(self, sc, every_s: float = 5.0) -> None:
        self.first = int(sc.ids()[0])
        kp = sc.params.kp
        self.true = (sc.robots[0].gain[0] * kp[0], sc.robots[0].gain[1] * kp[1])
        self.every_s = every_s
        self.next = 0.0

    def __call__(self, t: float, total: float, view: dict) -> None:
        if t + 1e-9 < self.next:
            return
        self.next += self.every_s
        err = view["max_position_error_m"]
        k = view["k_hat"].get(self.first)
        parts = [f"t {t:5.1f}/{total:g} s", f"{view['alive']}/{view['robots']} agents alive",
                 "max |C-P| -" if err is None else f"max |C-P| {err:.3f} m"]
        if k is not None:
            parts.append(f"robot {self.first} K_hat ({k[0]:.3f}, {k[1]:.3f}), true "
                         f"({self.true[0]:g}, {self.true[1]:g})")
        print("fleet: " + " | ".join(parts), file=sys.stderr, flush=True)


def print_fleet_summary(s: dict, out) -> None:
    """The few lines a user reads after a fleet run; a summary without the launcher's part
    (the launcher died) shows "-" for what it lacks."""
    f = s["fleet"]
    st = s["settling_time_s"]
    lat = f.get("gossip_latency_ms", {})
    print(f"{s['scenario']}: {f.get('processes', '-')} processes, {s['sim_time_s']:g} s "
          f"simulated, start-up {_num(f.get('startup_s'), '.1f')} s")
    print(f"settling: position {_fmt(st['position'])}, estimate {_fmt(st['estimate'])}, "
          f"weights {_fmt(st['weights'])}; final cost {_num(s['final_cost'], '.4g')}")
    print(f"gossip latency p50 {_num(lat.get('p50'), '.2f')} ms, p99 "
          f"{_num(lat.get('p99'), '.2f')} ms; deadline misses {f.get('deadline_misses', '-')}; "
          f"dropped by impairment {f.get('messages_dropped_by_impairment', '-')}; rejected "
          f"{f.get('messages_rejected_by_validation', '-')}; crashes {f.get('crashes', '-')}")
    if "deliveries_per_agent_s" in f:
        print(f"gossip {s.get('gossip', 'all')}: {_num(f.get('deliveries_per_agent_s'), '.1f')} "
              f"deliveries per agent-second, {s.get('uncertified_steps', '-')} uncertified steps")
    for o in f.get("fault_outcomes", []):
        parts = [f"{k} {o[k]}" for k in ("detect_s", "absorbed_s", "reconverged_s", "rejoin_s") if k in o]
        print(f"fault {o['kind']} robot {o['robot']} at {o['at_s']:g} s: " + ", ".join(parts))
    print(f"outputs: {out} (summary.json, timeseries.npz, fig*.png, region_ratios.md, logs/)")
    mcap = Path(out) / "run.mcap"
    if mcap.is_file():
        print(f"replay: {mcap} (open in Foxglove)")


_COMPILING = ("run", "compare", "report", "fleet")  # the subcommands that compile kernels


def start_compile_progress(words: list[str]):
    """The progress line of the kernels' compilation (swarm/compile_progress.py) for a
    subcommand that compiles them (not with --quiet), started before anything imports numpy or
    numba (seconds on a loaded machine), so that a first run says at once what it is doing; None
    for the other subcommands."""
    if not words or words[0] not in _COMPILING or {"--quiet", "-h", "--help"} & set(words):
        return None
    from swarm.compile_progress import start_progress
    from swarm.kernel_cache import numba_cache_dir

    return start_progress(f"simworld {words[0]}", numba_cache_dir())


def main(argv: list[str] | None = None) -> int:
    """Run the chosen subcommand; print the help when there is none."""
    compiling = start_compile_progress(sys.argv[1:] if argv is None else list(argv))
    try:
        return _main(argv, compiling)
    finally:
        if compiling is not None:
            compiling.stop()


def _main(argv: list[str] | None, compiling) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from simworld import run as runs

    progress = not getattr(args, "quiet", True)
    prog = f"simworld {args.command}"
    if compiling is not None:
        compiling.loaded()
    try:
        if args.command == "run":
            sc = runs.with_cells(runs.with_sensing(runs.load(args.scenario), args.sensing),
                                 args.cells)
            _print_run(runs.run(sc, args.estimator, args.duration, args.out, progress,
                                mcap=not args.no_mcap, gossip=args.gossip,
                                range_m=args.range_m))
        elif args.command == "compare" and args.seeds is not None:
            return _compare_seeds(args, progress)
        elif args.command == "compare":
            from simworld.outputs.report.tables import settling_table

            if args.sensing is not None and len(args.sensing) > 1:
                raise runs.RunError("--sensing: one preset without --seeds (got "
                                    f"{', '.join(args.sensing)})")
            sc = runs.with_sensing(runs.load(args.scenario),
                                   args.sensing[0] if args.sensing else None)
            results = runs.compare(sc, args.duration, args.out, progress=progress,
                                   mcap=not args.no_mcap)
            print(f"{sc.name}: hnn and base on seed {sc.seed}")
            print(settling_table({k: r.summary for k, r in results.items()}))
            print("outputs: " + ", ".join(str(r.out_dir) for r in results.values()))
        elif args.command == "summary":
            return _summary(args)
        elif args.command == "serve":
            return _serve(args)
        elif args.command == "fleet":
            return _fleet(args, progress)
        elif args.command == "inject":
            return _inject(args)
        elif args.command == "experiments":
            from simworld.experiments.cli import experiments

            return experiments(args)
        else:
            command = "simworld report " + " ".join(args.scenarios) + (
                f" --sensing {args.sensing}" if args.sensing else "") + (
                f" --docs {args.docs}" if args.docs else "") + (
                f" --duration {args.duration:g}" if args.duration else "")
            section = runs.report(args.scenarios, args.docs, args.duration, args.out,
                                  command, progress, mcap=not args.no_mcap,
                                  sensing=args.sensing)
            print(f"updated {args.docs}" if args.docs else section)
    except runs.RunError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"{prog}: error: {exc}; install foxglove-sdk (pip install -e .) or pass --no-mcap",
              file=sys.stderr)
        return 1
    except OSError as exc:
        where = f" {exc.filename}" if exc.filename else ""
        print(f"{prog}: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
