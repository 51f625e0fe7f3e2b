"""The `cosim` commands' bodies, imported once the arguments are parsed (`cosim.app.cli`).

Each takes the parsed arguments and returns an exit code; bad input raises
`ScenarioError` (one line, exit 2 in `cli.main`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cosim.app.options import apply_threads
from cosim.core.errors import ScenarioError
from cosim.scenarios import builtin_names, describe_keys, load

EXIT_OK = 0


def _cmd_scenarios() -> int:
    names = builtin_names()
    width = max(map(len, names), default=0)  # one column, however long a name
    for name in names:
        sys.stdout.write(f"{name:{width}s}  {load(name).description}\n")
    return EXIT_OK


def _cmd_keys() -> int:
    sys.stdout.write("\n".join(describe_keys()) + "\n")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    """`cosim run`: the library's `run` with the flags' values, then a summary line."""
    from cosim.app.api import run

    outside = [f"{flag} {v}" for flag, vs in (("--companion", args.companion),
               ("--vehicle", args.vehicle)) for v in vs]  # fmt: skip
    if outside:
        raise ScenarioError(
            f"cosim run: {outside[0]}: outside companions and vehicles run only in real time, "
            "with cosim serve (no lockstep with outside processes)"
        )
    scenario = load(args.scenario, args.overrides)
    seed = _seed(args, scenario)
    apply_threads(args.threads)
    out = args.out if args.out is not None else Path("out") / scenario.name
    result = run(scenario, seed=seed, mode=args.mode, out=out, tlog=args.tlog, rrd=args.rrd,
                 progress=not args.quiet, figures=args.figures, spawn=args.spawn,
                 rings=args.rings, rrd_msds=args.rrd_msds, force=args.force,
                 keep_snapshots=False, rrd_period_s=args.rrd_period_s)  # fmt: skip
    if not args.quiet:
        _print_summary(result.summary, out)
        if args.rrd is not None:
            sys.stdout.write(f"  rerun recording: {args.rrd}\n")
    return EXIT_OK


def _seed(args: argparse.Namespace, scenario) -> int:
    """--seed, else the scenario's own seed, else 0 (negative: one line, exit 2)."""
    seed = args.seed if args.seed is not None else (scenario.seed or 0)
    if seed < 0:
        raise ScenarioError(f"--seed {seed}: must be ≥ 0")
    return seed


def _cmd_serve(args: argparse.Namespace) -> int:
    """`cosim serve`: the swarm on UDP, paced to the wall clock, until its end or Ctrl-C."""
    from cosim.app.recording import rerun_observer
    from cosim.app.runner import run_scenario
    from cosim.app.serving import open_ended, serve_options, serve_resources
    from cosim.live.served import Served

    scenario = open_ended(load(args.scenario, args.overrides), args.duration_s)
    seed = _seed(args, scenario)
    apply_threads(args.threads)
    options = serve_options(
        scenario.params.L, speed=args.speed, vehicle_base_port=args.vehicle_base_port,
        api_base_port=args.api_base_port, radio_base_port=args.radio_base_port, gcs=args.gcs,
        bind=args.bind, signing_key=_signing_key(args.signing_key), companions=args.companion,
        vehicles=args.vehicle,
    )  # fmt: skip
    out = args.out if args.out is not None else Path("out") / f"{scenario.name}-serve"

    def factory(params, seed_, taps):
        served = Served(params, seed_, taps, options)
        sys.stdout.write(served.endpoint_table() + "\n")
        sys.stdout.flush()
        if args.endpoints_json is not None:
            served.write_endpoints_json(args.endpoints_json)
        return served

    recording = args.rrd is not None or args.spawn
    resources = serve_resources(scenario, args.duration_s is None, recording=recording,
                                figures=args.figures, force=args.force)  # fmt: skip
    observers = rerun_observer(args.rrd, scenario, seed, "serve", spawn=args.spawn,
                               period_s=args.rrd_period_s)  # fmt: skip
    try:
        summary = run_scenario(scenario, seed, out, "serve", observers=observers,
                               tlog=args.tlog, figures=args.figures, factory=factory,
                               resources=resources, rrd=args.rrd)  # fmt: skip
    finally:
        for o in observers:
            o.close()
    f = summary["final"]
    sys.stdout.write(
        f"{summary['scenario']} served for {f.get('t_s', 0):g} s: coverage "
        f"{f.get('coverage', float('nan')):.3f}, {f.get('components', '?')} component(s); "
        f"outputs in {out}/\n"
    )
    return EXIT_OK


def _signing_key(path: Path | None) -> bytes | None:
    """`--signing-key FILE`'s secret (None without it)."""
    if path is None:
        return None
    from cosim.mavlink.signing import SigningError, load_key

    try:
        return load_key(path)
    except SigningError as exc:
        raise ScenarioError(str(exc)) from None


def _cmd_place(args: argparse.Namespace) -> int:
    from cosim.app.place import METHODS, write_placement

    if args.method not in METHODS:
        raise ScenarioError(f"place: method {args.method!r}: one of {', '.join(METHODS)}")
    scenario = load(args.scenario, args.overrides)
    seed = _seed(args, scenario)
    out = args.out or Path("out") / f"place-{args.method}-{scenario.params.L}"
    d = write_placement(out, args.method, scenario.params, seed)
    sys.stdout.write(
        f"{args.method}, L = {d['L']}: coverage {d['coverage']:.3f}, information penetration "
        f"{d['info_penetration']:.3f}, Fiedler {d['fiedler']:.4f}, {d['components']} "
        f"component(s); {out}/placement.json, placement.png\n"
    )
    return EXIT_OK


def _cmd_sweep(args: argparse.Namespace) -> int:
    from cosim.app.sweep import sweep_file_main

    return sweep_file_main(args.file, args.out, args.workers, args.scheduler,
                           args.local_cluster, args.quiet, force=args.force,
                           threads=args.threads)  # fmt: skip


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from cosim.app.reproduce import Config, ReproduceError, reproduce
    from cosim.app.reproduce.pipeline import planned_runs
    from cosim.app.resources import check_sweep_resources
    from cosim.app.sweep import header

    if args.seeds is not None and args.seeds < 2:
        raise ScenarioError(f"--seeds {args.seeds}: must be ≥ 2 (for a confidence interval)")
    if args.workers < 1:
        raise ScenarioError(f"--workers {args.workers}: must be ≥ 1")
    cfg = Config.quick(args.seeds) if args.quick else Config(seeds=args.seeds or 10)
    planned = planned_runs(cfg)
    if args.scheduler is None:  # before the first line: a refusal is one line, as cosim run's
        check_sweep_resources(planned, args.workers, force=args.force, what="reproduction",
                              threads=args.threads)  # fmt: skip
    modes = sorted({v.mode for v in cfg.chosen()} | ({"cosim"} if cfg.outage else set()))
    runs = sum(n for _, _, n in planned)
    outage = f" (the ground outage: seeds 0-{cfg.outage_seeds - 1})" if cfg.outage else ""
    sys.stdout.write(header("reproduce", modes, list(range(cfg.seeds)), runs, args.workers,
                            outage) + "\n")  # fmt: skip
    sys.stdout.flush()
    try:
        rep = reproduce(args.out, cfg, args.workers, args.scheduler, args.local_cluster,
                        checked=True, threads=args.threads)  # fmt: skip
    except ReproduceError as exc:
        sys.stderr.write(f"cosim reproduce: error: {exc}\n")
        return 1
    for row in rep["claims"]:
        sys.stdout.write(f"{row['verdict']:>10}  {row['claim']}: {row['measured']}\n")
    sys.stdout.write(f"{len(rep['figures'])} figures and {rep['markdown']} in "
                     f"{rep['wall_s']:.1f} s\n")  # fmt: skip
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from cosim.observe.recorder import RecordingError
    from cosim.observe.replay import ReplayError, replay

    if args.rrd is None and not args.spawn:
        raise ScenarioError("replay: give --rrd OUT.rrd, --spawn or both")
    if not args.sample_period > 0:
        raise ScenarioError(f"--sample-period {args.sample_period}: must be > 0")
    try:
        stats = replay(args.tlog, args.rrd, args.spawn, args.sample_period, args.overrides)
    except (ReplayError, RecordingError) as exc:
        raise ScenarioError(str(exc)) from None
    networks = stats["networks"]
    sys.stdout.write(
        f"{args.tlog[0]}: {stats['maps']} MAPs, {stats['samples']} samples over "
        f"{stats['duration_s']:.1f} s from {networks} MAVLink network{'s' if networks > 1 else ''}"
        + (f"; recording in {args.rrd}" if args.rrd else "")
        + "\n"
    )
    return EXIT_OK


def _cmd_repair(args: argparse.Namespace) -> int:
    from cosim.app.repair import RepairError, repair

    try:
        lines = repair(args.path)
    except RepairError as exc:
        raise ScenarioError(str(exc)) from None
    sys.stdout.write("".join(f"{line}\n" for line in lines))
    return EXIT_OK


def _cmd_plot(args: argparse.Namespace) -> int:
    from cosim.observe.figures import FigureError, render

    if not args.dir.is_dir():
        raise ScenarioError(f"plot: {args.dir}: no such directory")
    try:
        paths = render(args.dir)
    except FigureError as exc:
        raise ScenarioError(str(exc)) from None
    sys.stdout.write("wrote " + ", ".join(str(p) for p in paths) + "\n")
    return EXIT_OK


def _print_summary(summary: dict, out: Path) -> None:
    f = summary["final"]
    sys.stdout.write(
        f"{summary['scenario']} (seed {summary['seed']}, {summary['mode']}): "
        f"t = {f['t_s']:g} s, coverage {f['coverage']:.3f}, "
        f"information penetration {f['info_penetration']:.3f}, "
        f"Fiedler {f['fiedler']:.4f}, alive MAPs {f['alive_maps']}, "
        f"{f['components']} component(s)\n"
        f"  {summary['steps']} steps in {summary['wall_time_s']:.2f} s "
        f"({summary['steps_per_s']:.0f} steps/s, {summary['realtime_factor']:.1f}x real time; "
        f"{summary['load_s']:.1f} s loading compiled code before); outputs in {out}/\n"
    )


COMMANDS = {
    "scenarios": lambda _args: _cmd_scenarios(), "keys": lambda _args: _cmd_keys(),
    "run": _cmd_run, "serve": _cmd_serve, "place": _cmd_place, "replay": _cmd_replay,
    "plot": _cmd_plot, "sweep": _cmd_sweep, "repair": _cmd_repair,
    "reproduce": _cmd_reproduce,
}  # fmt: skip
