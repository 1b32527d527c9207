"""The ``roadbn`` command line (also ``python -m streams``).

Exit codes: 0 done; 1 an output could not be written (a full disk, an I/O
error); 2 bad input or arguments; 130 interrupted (Ctrl-C), 143 terminated
(SIGTERM), 129 hung up (SIGHUP). Every failure ends with a one-line message
on stderr, never a traceback, and leaves no partial output behind: an
existing output file is replaced only by a complete new one.
"""
from __future__ import annotations

import argparse
import csv
import logging
import os
import signal
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .files import (PENDING_SIGNAL, Interrupted, OutputError, OutputPathError, atomic_file, check_output,
                    raise_if_interrupted, repeated, write_table, write_table_atomic)
from .plots import MissingExtra

if TYPE_CHECKING:
    from dbn.domain import DomainResult

EXIT_OUTPUT = 1
EXIT_USAGE = 2


def _raise_interrupted(signum, frame):
    """Raise the signal as an exception where the program is. One raised inside a callback from C
    (numba's compiler calls back into Python, the garbage collector calls ``__del__``) is dropped
    there (:func:`_quiet_unraisable`): the signal is also noted, and the replay loops raise it at
    their next batch (``files.raise_if_interrupted``)."""
    PENDING_SIGNAL[:] = [signum]
    raise_if_interrupted()


def _quiet_unraisable(hook):
    """``sys.unraisablehook`` that says nothing of a noted signal's exception dropped in a callback (it is
    raised again at the next batch) and passes everything else to ``hook``."""
    def quiet(unraisable):
        if PENDING_SIGNAL and isinstance(unraisable.exc_value, (KeyboardInterrupt, Interrupted)):
            return
        hook(unraisable)
    return quiet


class UsageError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


def write_csv_atomic(path: Path, header: Iterable[str], rows: Iterable[Iterable[object]]) -> None:
    """Write a CSV file so that a failure leaves no partial file behind."""
    with atomic_file(path) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)


def _seed(text: str) -> int:
    """A ``--seed``: a whole number that numpy's generators take."""
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= seed < 2 ** 63:
        raise argparse.ArgumentTypeError(f"{seed} must be within 0..2^63-1")
    return seed


def _check_output(path: str | None, suffix: str) -> Path | None:
    return None if path is None else check_output(path, (suffix,))


def cmd_domain(args: argparse.Namespace) -> int:
    import dbn
    from dbn.domain import evaluate

    out = _check_output(args.out, ".csv")
    plot = _check_output(args.plot, ".png")
    try:
        net = dbn.paper_network(camera=args.camera)
    except ValueError as err:
        raise UsageError(str(err)) from None
    results = evaluate(net)
    camera_note = (f"camera matrix from {args.camera}" if args.camera else
                   "ILLUSTRATIVE camera matrix (not the paper's; rows with C are not the paper's numbers)")
    print(f"Average distance to the truth over all {_n_assignments(net):,} assignments with p > 0; {camera_note}")
    print(format_domain_table(results))
    if out:
        write_csv_atomic(out, ["target", "sensors", "metric", "value"],
                         [(r.target, r.sensors_label, r.metric, f"{r.value:.10g}") for r in results])
        print(f"wrote {out}")
    if plot:
        from .plots import plot_domain

        plot_domain(results, plot, title=camera_note)
        print(f"wrote {plot}")
    return 0


def _n_assignments(net) -> int:
    from dbn.domain import full_joint

    return int((full_joint(net) > 0).sum())


def format_domain_table(results: Sequence[DomainResult]) -> str:
    targets = list(dict.fromkeys(r.target for r in results))
    subsets = list(dict.fromkeys(r.sensors_label for r in results))
    value = {(r.target, r.sensors_label): r for r in results}
    heads = [f"{t} ({value[t, subsets[0]].metric})" for t in targets]
    width = max(len(s) for s in subsets) + 2
    lines = ["sensors".ljust(width) + "".join(h.rjust(len(h) + 3) for h in heads)]
    for s in subsets:
        cells = "".join(f"{value[t, s].value:.3f}".rjust(len(h) + 3) for t, h in zip(targets, heads))
        lines.append(s.ljust(width) + cells)
    return "\n".join(lines)


def _smooth(text: str | None) -> str | float | None:
    """--smooth's value: 'drive' or a lag in seconds (other text is passed on, for the replay to refuse)."""
    if text is None or text == "drive":
        return text
    try:
        return float(text)
    except ValueError:
        return text  # refused, with what is allowed, where the replay's settings are checked


def cmd_replay(args: argparse.Namespace) -> int:
    import glob

    import pyarrow as pa

    from .replay import LogError, lean_process, replay

    # the program itself (not main() called by a Python program), replaying with its own workers (not Ray's)
    if args.own_process and args.engine == "local":
        lean_process()
    # the command owns its process: Arrow's default pool keeps the buffers of batches already written,
    # the system allocator hands them back (peak memory about 10 % lower, bench/README.md)
    pa.set_memory_pool(pa.system_memory_pool())
    out = Path(args.out)
    dataset = (len(args.inputs) > 1 or any(Path(i).is_dir() or glob.has_magic(i) for i in args.inputs)
               or out.is_dir() or not out.suffix)
    settings = dict(every=args.every, time_unit=args.time_unit, max_gap=args.max_gap, config=args.config,
                    bus_time_unit=args.bus_time_unit, float32=args.float32, columns=args.columns,
                    smooth=_smooth(args.smooth))
    try:
        if dataset:
            from .fleet import replay_dataset

            c = replay_dataset(args.inputs, out, jobs=args.jobs, resume=args.resume, bus=args.bus,
                               progress=not args.quiet, engine=args.engine, address=args.address, **settings)
            skipped = f" ({c['skipped']:,} already there, skipped)" if c["skipped"] else ""
            print(f"wrote {c['drives']:,} drives, {c['rows']:,} rows to {out}{skipped}")
            return 0
        if args.resume or args.jobs not in (None, 1) or args.engine != "local" or args.address:
            raise UsageError("--jobs, --resume, --engine and --address are for a dataset folder: give -o a folder "
                             "(no .parquet suffix)")
        n = replay(args.inputs[0], out, progress=not args.quiet, bus=args.bus, **settings)
    except LogError as err:
        raise UsageError(str(err)) from None
    print(f"wrote {n:,} rows to {out}")
    return 0


def _config(path):
    from .config import ConfigError, load_config

    try:
        return load_config(path)
    except ConfigError as err:
        raise UsageError(str(err)) from None


def cmd_config(args: argparse.Namespace) -> int:
    from .config import default_toml, to_toml

    if args.check:
        if args.config or args.out:
            raise UsageError("--check validates one file: give it without --config and -o")
        config = _config(args.check)
        print(f"{args.check}: valid (digest {config.digest()})")
        return 0
    text = default_toml() if args.config is None else to_toml(_config(args.config), header=(
        f"roadbn configuration resolved from {args.config}: every key, the file's values and the defaults."))
    if args.out:
        out = check_output(args.out, (".toml",))
        with atomic_file(out) as tmp:
            tmp.write_text(text)
        print(f"wrote {out}")
    else:
        sys.stdout.write(text)
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    from .fit import fit, write_fit
    from .replay import LogError

    inputs = list(args.logs) + list(args.bus or []) + list(args.truth or []) + ([args.config] if args.config else [])
    out = check_output(args.out, (".toml",), inputs=inputs)
    config = _config(args.config)

    def shown(iteration, ll):
        if not args.quiet:
            print(f"iteration {iteration}: log-likelihood {ll:,.3f}", file=sys.stderr)

    try:
        rates = None if args.rates is None else [r for r in args.rates.split(",") if r and r != "none"]
        result = fit(args.logs, args.bus, args.truth, config, iterations=args.iterations,
                     strength=args.prior_strength, time_unit=args.time_unit, bus_time_unit=args.bus_time_unit,
                     progress=shown, rates=rates, jobs=(os.cpu_count() or 1) if args.jobs is None else args.jobs,
                     engine=args.engine, address=args.address)
    except LogError as err:
        raise UsageError(str(err)) from None
    toml, report = write_fit(result, out)
    print(f"fitted {result.drives} drive(s), {result.readings:,} readings, "
          f"{'with' if result.supervised else 'without'} a reference, {len(result.log_likelihood)} iterations; "
          f"wrote {toml} and {report}")
    return 0


def _engine_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="where the drives run: local processes (default) or a Ray cluster (pip install "
                        "'roadbn[ray]')")
    p.add_argument("--address", metavar="ADDRESS", help="with --engine ray: the cluster's address (default: start a "
                                                        "local one of --jobs workers)")


def cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibration import MAX_FACTOR_STD, calibrate
    from .config import to_toml
    from .replay import LogError, read_bus

    out = check_output(args.out, (".toml",), inputs=[args.bus] + ([args.config] if args.config else []))
    config = _config(args.config)
    if not 0.05 <= args.mu <= 1.5:
        raise UsageError(f"--mu {args.mu:g} must be within 0.05..1.5")
    try:
        result = calibrate(read_bus(args.bus, config, args.time_unit), config, mu=args.mu)
    except (LogError, ValueError) as err:
        raise UsageError(str(err)) from None
    if result.std > MAX_FACTOR_STD:
        raise UsageError(f"{args.bus}: the bus signals determine the slip stiffness only to a factor of "
                         f"{result.factor:.3g} +- {result.std:.2g} ({result.samples:,} samples; at most "
                         f"+- {MAX_FACTOR_STD:g} is written): give a longer drive that speeds up and brakes gently")
    v = result.config.vehicle
    note = (f"roadbn configuration: vehicle.slip_stiffness calibrated on {args.bus} ({result.samples:,} bus samples, "
            f"{result.drives} drive{'s' if result.drives != 1 else ''}, mu_max taken as {args.mu:g}): "
            f"{config.vehicle.slip_stiffness:g} x {result.factor:.4f} +- {result.std:.4f} = {v.slip_stiffness:.4g}; "
            "every other key as " + (f"in {args.config}" if args.config else "the defaults") + ".")
    with atomic_file(out) as tmp:
        tmp.write_text(to_toml(result.config, header=note))
    print(f"slip stiffness {config.vehicle.slip_stiffness:g} -> {v.slip_stiffness:.4g} per unit slip and load "
          f"(factor {result.factor:.4f} +- {result.std:.4f}, {result.samples:,} samples)")
    print(f"wrote {out}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from .scenarios import describe, simulate_drive

    if args.list:
        print(describe())
        return 0
    if not args.scenario or not (args.out or args.recording):
        raise UsageError("give --scenario NAME and -o LOG or --recording FOLDER (or --list)")
    out = _check_output(args.out, ".parquet")
    truth = _check_output(args.truth, ".parquet")
    bus = _check_output(args.bus, ".parquet")
    named = [(flag, p) for flag, p in (("-o", out), ("--truth", truth), ("--bus", bus)) if p is not None]
    twice = repeated([p for _, p in named])
    if twice is not None:
        (flag, p), (other_flag, _) = named[twice[0]], named[twice[1]]
        raise UsageError(f"{flag} {p}: is also {other_flag}; give each output its own file")
    recording = Path(args.recording) if args.recording else None
    if recording is not None and recording.exists() and not recording.is_dir():
        raise UsageError(f"--recording {recording}: is a file; give a folder")
    config = _config(args.config)
    try:
        sim = simulate_drive(args.scenario, seed=args.seed, config=config,
                             observer_events=bus is None and recording is None)
    except ValueError as err:
        raise UsageError(str(err)) from None
    drive = sim.log.column("drive")[0].as_py()
    if out:
        write_table_atomic(sim.log, out)
        print(f"wrote {sim.log.num_rows:,} events to {out}"
              + (" (no friction-observer events: replay it with the bus table)" if bus or recording else ""))
    if truth:
        write_table_atomic(sim.truth, truth)
        print(f"wrote {sim.truth.num_rows:,} truth rows to {truth}")
    if bus:
        write_table_atomic(sim.bus, bus)
        print(f"wrote {sim.bus.num_rows:,} bus samples to {bus}")
    if recording is not None:
        from .recording import write_recording

        recording.mkdir(parents=True, exist_ok=True)
        for path in write_recording(recording, drive, sim.log, sim.bus, config.vehicle.steering_ratio):
            print(f"wrote {path}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import format_table, run_demo

    config = _config(args.config)
    try:
        result = run_demo(args.out, seed=args.seed, plot=not args.no_plot, scenario=args.scenario, config=config,
                          progress=not args.quiet)
    except ValueError as err:
        raise UsageError(str(err)) from None
    what = "The paper's test-track drive" if args.scenario == "test-track" else f"The {args.scenario} drive"
    import numpy as np

    from .config import Config

    camera = ("the illustrative" if np.array_equal(config.camera_matrix, Config().camera_matrix)
              else f"{args.config}'s")
    print(f"{what}, simulated (seed {args.seed}) with its bus signals, the friction observer run inside the "
          f"replay; replayed four ways; {camera} camera matrix")
    print(format_table(result["metrics"]))
    for f in result["files"]:
        print(f"wrote {f}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluation import EvaluationError, evaluate
    from .replay import LogError

    out = check_output(args.out, (f".{'txt' if args.format == 'text' else args.format}",),
                       inputs=[args.estimates, args.truth]) if args.out else None
    plot = _check_output(args.plot, ".png")
    try:
        ev = evaluate(args.estimates, args.truth, time_unit=args.time_unit)
    except (LogError, EvaluationError) as err:
        raise UsageError(str(err)) from None
    drive = next(iter(ev.scored)) if args.drive is None else args.drive
    if drive not in ev.scored:
        raise UsageError(f"--drive {args.drive!r}: no such scored drive (scored: {', '.join(list(ev.scored)[:10])})")
    text = {"text": ev.to_text, "csv": ev.to_csv, "json": lambda: ev.to_json() + "\n"}[args.format]()
    if out:
        with atomic_file(out) as tmp:
            tmp.write_text(text)
    else:
        sys.stdout.write(text)
    if plot:
        from .plots import plot_evaluation

        plot_evaluation(ev, drive, plot)
    for path in (out, plot):
        if path:
            print(f"wrote {path}", file=sys.stderr if out is None else sys.stdout)
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from .importing import EXAMPLE_MAP, ImportFileError, import_files, load_map

    if args.example_map:
        sys.stdout.write(EXAMPLE_MAP)
        return 0
    if not args.logs or not args.map or not args.out:
        raise UsageError("give LOG... --map MAP.toml -o EVENTS.parquet (or --example-map)")
    inputs = list(args.logs) + [args.map] + ([args.config] if args.config else [])
    out = check_output(args.out, (".parquet", ".arrow", ".feather"), inputs=inputs)
    bus = check_output(args.bus, (".parquet", ".arrow", ".feather"), inputs=inputs + [args.out]) if args.bus else None
    config = _config(args.config)
    try:
        imap = load_map(args.map)
        if bus and not imap.bus:
            raise ImportFileError(f"{args.map}: names no [bus.COLUMN] table, so there is no bus table to write; "
                                  "leave out --bus or map the bus signals (roadbn import --example-map)")
        result = import_files(args.logs, imap, drive=args.drive, bus=bus is not None, config=config,
                              progress=not args.quiet)
    except ImportFileError as err:
        raise UsageError(str(err)) from None
    with atomic_file(out) as tmp_events:
        write_table(result.events, tmp_events, out)
        if bus:
            with atomic_file(bus) as tmp_bus:
                write_table(result.bus, tmp_bus, bus)
    counts = ", ".join(f"{k} {v:,}" for k, v in result.counts.items() if k != "bus rows")
    print(f"drive {result.drive}: {result.events.num_rows:,} events ({counts or 'no sensors mapped'})")
    for note in result.notes:
        print(f"note: {note}")
    if imap.bus and not bus:
        print("note: the map's bus signals were not read (give --bus BUS.parquet to write the bus table)")
    print(f"wrote {out}")
    if bus:
        print(f"wrote {result.bus.num_rows:,} bus rows to {bus}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="roadbn",
        description="Road condition and tire-road friction estimation with Bayesian networks.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"roadbn {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress bar, only warnings and errors")
    common.add_argument("-v", "--verbose", action="store_true", help="also say what is being done (logging INFO)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("domain", parents=[common],
                       help="the paper's model evaluation over the whole domain (section 5)",
                       description="Average Hellinger (R, W) and Wasserstein (mu_max) distance over every "
                                   "assignment with p > 0, for every subset of the sensor groups C, T, RCS, FO.")
    p.add_argument("--out", metavar="FILE.csv", help="write the table as CSV (target, sensors, metric, value)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the three panels of the paper's Fig. 5")
    p.add_argument("--camera", metavar="MATRIX", help="a camera confusion matrix file (JSON or CSV) "
                                                       "instead of the illustrative one")
    p.set_defaults(func=cmd_domain)

    p = sub.add_parser("replay", parents=[common],
                       help="filter a logged drive: event log in, estimate table out",
                       description="Replay an event log (Parquet or Arrow IPC) through the dynamic filter, "
                                   "each drive on its own, and write the estimate table (one row per event).")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="the event log(s): files, folders (Parquet or Arrow "
                                                              "datasets, hive-partitioned or not) or globs")
    p.add_argument("-o", "--out", required=True, help="the estimate table to write: a .parquet or .arrow file, or a "
                                                      "folder for a dataset partitioned by drive")
    p.add_argument("--jobs", type=int, metavar="N", help="replay drives in N processes (default: every core; "
                                                         "dataset folders only)")
    _engine_arguments(p)
    p.add_argument("--resume", action="store_true", help="keep the drives already in the output folder; replay the "
                                                         "rest (after a crash or a kill)")
    p.add_argument("--every", type=float, metavar="SECONDS",
                   help="one row per drive every SECONDS (at least 0.001) instead of one per event")
    p.add_argument("--max-gap", type=float, default=60.0, metavar="SECONDS",
                   help="with --every: no grid rows more than SECONDS after the latest event (default 60)")
    p.add_argument("--time-unit", choices=["s", "ms", "us", "ns"],
                   help="the unit of numeric times in column t (required for integer times)")
    p.add_argument("--bus", metavar="BUS", help="a bus table (.parquet or Arrow IPC): run the car's friction "
                                               "observer on it inside the replay, one per drive")
    p.add_argument("--bus-time-unit", choices=["s", "ms", "us", "ns"],
                   help="the unit of numeric times in the bus table's column t (default: --time-unit)")
    p.add_argument("--config", metavar="CAR.toml", help="the car's configuration (see roadbn config)")
    p.add_argument("--float32", action="store_true", help="store the probabilities as float32 (a smaller table)")
    p.add_argument("--columns", metavar="LIST", help="keep only these posterior columns or groups, comma-separated: "
                                                     "R, W, T, P, mu, mu_stats, log_evidence or column names")
    p.add_argument("--smooth", metavar="LAG|drive",
                   help="revise every row with the readings after it: 'drive' with the whole drive's (offline), "
                        "LAG seconds with at least LAG and under 2 LAG of look-ahead")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("simulate", parents=[common],
                       help="simulate a scenario into an event log and a truth table",
                       description="Simulate a drive (the vehicle, its sensors and the friction observer) "
                                   "and write its event log and truth table as Parquet.")
    p.add_argument("--scenario", metavar="NAME", help="test-track, winter, rain or dropouts (see --list)")
    p.add_argument("-o", "--out", metavar="LOG.parquet", help="the event log to write")
    p.add_argument("--truth", metavar="TRUTH.parquet", help="also write the truth table")
    p.add_argument("--seed", type=_seed, default=0, help="the random seed, 0..2^63-1 (default 0)")
    p.add_argument("--bus", metavar="BUS.parquet", help="also write the bus table; the event log then holds no "
                                                       "friction-observer events (replay runs the observer)")
    p.add_argument("--recording", metavar="FOLDER", help="also write the drive as a data logger would have recorded "
                                                        "it: an MDF4 file of CAN frames, its DBC and the import map")
    p.add_argument("--config", metavar="CAR.toml", help="simulate this car and its sensors (see roadbn config); "
                                                        "the test-track scenario adds its camera faults (wet "
                                                        "concrete read as snow, wet cobblestone now and then as "
                                                        "dry) on top of the configured matrices")
    p.add_argument("--list", action="store_true", help="name and describe the scenarios")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", parents=[common],
                       help="the paper's experiment: simulate the test track, replay it four ways",
                       description="Simulate the paper's test-track drive, replay it with the camera alone, "
                                   "the paper's static network, the dynamic filter and its smoother, print "
                                   "the paper's Table 7 for all four, and write the tables and a picture of "
                                   "the drive.")
    p.add_argument("--out", default="roadbn-demo", help="the folder to write into (default roadbn-demo)")
    p.add_argument("--seed", type=_seed, default=0, help="the random seed, 0..2^63-1 (default 0)")
    p.add_argument("--no-plot", action="store_true", help="skip the picture (no matplotlib needed)")
    p.add_argument("--scenario", default="test-track", help="another scenario (see roadbn simulate --list)")
    p.add_argument("--config", metavar="CAR.toml", help="simulate and replay this car and its sensors")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("import", parents=[common],
                       help="turn measurement files (MDF4, BLF, ASC, CSV) into an event log and a bus table",
                       description="Read a drive's measurement files (MDF4 with decoded channels or CAN bus "
                                   "logging, BLF and ASC CAN logs through a DBC, CSV) through a map file that "
                                   "names each sensor's and bus column's channel and its conversion, and write "
                                   "the event log (and the bus table). Several files of one drive are imported "
                                   "together, placed by their start times.")
    p.add_argument("logs", nargs="*", metavar="LOG", help="the measurement file(s) of one drive")
    p.add_argument("--map", metavar="MAP.toml", help="the map: channels and conversions (see --example-map)")
    p.add_argument("-o", "--out", metavar="EVENTS.parquet", help="the event log to write")
    p.add_argument("--bus", metavar="BUS.parquet", help="also write the bus table (the map's [bus.*] signals)")
    p.add_argument("--drive", metavar="NAME", help="the drive id (default: the first file's name)")
    p.add_argument("--config", metavar="CAR.toml", help="the car's configuration (the acoustic thresholds for "
                                                       "a sensor that codes its levels)")
    p.add_argument("--example-map", action="store_true", help="print a complete, commented map")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser("evaluate", parents=[common],
                       help="score an estimate table against a reference (truth) table",
                       description="Score the estimates of each drive on the truth table's own time grid (the "
                                   "latest estimate at or before each truth sample): the paper's Table 7 "
                                   "(accuracy and Hellinger distance of pavement and weather), mu_max's "
                                   "Wasserstein distance and 90 %% interval, calibration, and the delay until a "
                                   "change of weather or pavement is detected; per drive and pooled.")
    p.add_argument("estimates", help="the estimate table (roadbn replay's output, .parquet or Arrow IPC)")
    p.add_argument("truth", help="the truth table: drive (optional), t, and any of R, W, mu_max")
    p.add_argument("--format", choices=["text", "csv", "json"], default="text", help="the output (default text)")
    p.add_argument("-o", "--out", metavar="FILE", help="write the figures to FILE (.txt, .csv or .json by "
                                                      "--format) instead of printing them")
    p.add_argument("--plot", metavar="FILE.png", help="draw a drive's truth against its posteriors, and the "
                                                     "reliability diagram")
    p.add_argument("--drive", help="the drive to draw (default: the first scored one)")
    p.add_argument("--time-unit", choices=["s", "ms", "us", "ns"], help="the unit of integer times in the "
                                                                       "truth's column t")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("fit", parents=[common],
                       help="fit the sensor tables (and with a reference the rates) to your drives",
                       description="Fit the camera's confusion matrices, the acoustic sensors' Table 6, the "
                                   "friction observer's Table 5 and, with a reference, the model's rates to logged "
                                   "drives by expectation-maximisation on the dynamic network (the smoother's "
                                   "expected counts; the starting tables as a Dirichlet prior, the starting rates as "
                                   "a log-normal one), supervised when a reference gives R and W. Writes a "
                                   "configuration that replay --config reads, and a report beside it.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="event logs (.parquet or Arrow IPC), one or more drives each")
    p.add_argument("-o", "--out", required=True, metavar="FITTED.toml", help="the configuration to write")
    p.add_argument("--bus", nargs="+", metavar="BUS", help="bus tables, one per log in the same order: the "
                                                          "friction observer runs on them as in replay")
    p.add_argument("--truth", nargs="+", metavar="TRUTH", help="reference tables (drive, t, R, W) for a "
                                                              "supervised fit")
    p.add_argument("--config", metavar="START.toml", help="the configuration to start from (its tables are the "
                                                          "prior's centre)")
    p.add_argument("--iterations", type=int, default=20, help="at most this many EM iterations (default 20)")
    p.add_argument("--prior-strength", type=float, default=50.0, metavar="N",
                   help="the prior's weight in readings per table row (default 50)")
    p.add_argument("--rates", metavar="NAME,...", help="the model parameters to fit, comma-separated, or 'none' "
                                                       "(default with --truth: segment_length, precipitation_dwell, "
                                                       "weather_tau, weather_length, rcs_tau and the camera mode's "
                                                       "dwells; without: none)")
    p.add_argument("--jobs", type=int, metavar="N", help="processes that share the drives (default: every core)")
    _engine_arguments(p)
    p.add_argument("--time-unit", choices=["s", "ms", "us", "ns"], help="the unit of integer times in column t")
    p.add_argument("--bus-time-unit", choices=["s", "ms", "us", "ns"],
                   help="the unit of integer times in the bus tables (default: --time-unit)")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("calibrate", parents=[common],
                       help="calibrate a car's slip stiffness from its bus signals",
                       description="Estimate the car's slip stiffness from a bus table of ordinary driving "
                                   "(speeding up and braking gently on a dry road, far from the limit) and write "
                                   "the configuration with it.")
    p.add_argument("--bus", required=True, metavar="BUS", help="the bus table (.parquet or Arrow IPC)")
    p.add_argument("-o", "--out", required=True, metavar="CAR.toml", help="the configuration to write")
    p.add_argument("--config", metavar="START.toml", help="the car's configuration to start from")
    p.add_argument("--mu", type=float, default=1.0, help="mu_max of the roads driven (default 1.0, dry)")
    p.add_argument("--time-unit", choices=["s", "ms", "us", "ns"], help="the unit of integer times in column t")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("config", parents=[common],
                       help="print the complete default configuration file (or check one)",
                       description="Print the configuration file of a car: every table and key with its unit, "
                                   "meaning and allowed range. With --config, the file's values resolved "
                                   "(the rest at their defaults); with --check, only validate it.")
    p.add_argument("--config", metavar="CAR.toml", help="resolve this file instead of the defaults")
    p.add_argument("--check", metavar="CAR.toml", help="validate this file and print its digest")
    p.add_argument("-o", "--out", metavar="FILE.toml", help="write the file instead of printing it")
    p.set_defaults(func=cmd_config)
    return parser


def _logging(level: int) -> None:
    """roadbn's log messages (what is not a command's output) on the current stderr, at ``level``."""
    logger = logging.getLogger("streams")
    for handler in [h for h in logger.handlers if getattr(h, "roadbn", False)]:
        logger.removeHandler(handler)
    handler = logging.StreamHandler(sys.stderr)
    handler.roadbn = True
    handler.setFormatter(logging.Formatter("roadbn: %(message)s"))
    logger.addHandler(handler)
    logger.setLevel(level)


def main(argv: Sequence[str] | None = None, own_process: bool = False) -> int:
    """The command line ``argv`` (default: the program's); its exit code. ``own_process``: the process is
    the program's own (:func:`run`), which ``roadbn replay`` then keeps lean (``streams.replay.lean_process``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.own_process = own_process
    _logging(logging.ERROR if args.quiet else logging.INFO if args.verbose else logging.WARNING)
    handlers = {}
    PENDING_SIGNAL.clear()
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        try:
            handlers[sig] = signal.signal(sig, _raise_interrupted)
        except ValueError:  # not the main thread: leave the signals alone
            break
    unraisable = sys.unraisablehook
    if handlers:
        sys.unraisablehook = _quiet_unraisable(unraisable)
    try:
        return args.func(args)
    except (UsageError, OutputPathError, MissingExtra) as err:
        return _fail(args, err, EXIT_USAGE)
    except OutputError as err:
        return _fail(args, err, EXIT_OUTPUT)
    except KeyboardInterrupt:
        return _fail(args, f"interrupted; {_left(args)}", 128 + signal.SIGINT)
    except Interrupted as err:
        return _fail(args, f"stopped by {signal.Signals(err.signum).name}; {_left(args)}", 128 + err.signum)
    except BrokenPipeError:  # the reader of stdout went away (roadbn ... | head)
        sys.stderr.close()
        return 0
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        sys.unraisablehook = unraisable


def run() -> None:
    """The program's entry point: :func:`main`, then its exit code. After a signal the process ends
    at once with that code (its clean-up has run), so that nothing later can turn it into another."""
    code = main(own_process=True)
    if code > 128:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)


def _left(args) -> str:
    """What an interrupted command leaves: nothing half-written, and in a dataset folder the drives done."""
    if args.command == "replay" and Path(args.out).is_dir():
        return "the drives already written stay whole, no drive is half-written (--resume goes on)"
    return "no output was left behind"


def _fail(args, message, code: int) -> int:
    print(f"roadbn {args.command}: error: {message}", file=sys.stderr)
    return code
