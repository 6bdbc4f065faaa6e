"""Command-line entry point `torchins`.

    torchins run [CONFIG] [--out DIR] [--runs N] [--instances K] [--set KEY=VALUE ...] [--workers W]
    torchins report DIR
    torchins calibrate DATA [--freq F] [--model M] [--method gmwm|avlr|both] [--out DIR] [--seed S]
                       [--columns SENSOR=COLS ...] [--units SENSOR=UNIT ...] [--time-column C] [--time-unit U]
                       [--max-tau-c S|recording|none] [--quiet]
    torchins tune CONFIG [--out DIR] [--iterations N] [--set KEY=VALUE ...]
    torchins budget CONFIG [--out DIR] [--filter NAME] [--instance I] [--set KEY=VALUE ...]
    torchins bench [--quick] [--device D] [--out FILE.json]
    torchins reference [--out FILE.md]
    torchins info

`run` validates the whole file first, then runs every cell (instance x filter) the output folder does not hold
yet and writes the report; rerunning resumes. Every command that writes files ends with one line naming them and
their folder. Bad input, and an output path that cannot be written, are
reported as one line `torchins: error: ...` on stderr with exit status 2, without a traceback.
"""
from __future__ import annotations

__all__ = ["build_parser", "info_lines", "main"]

import argparse
import math
import os
import pathlib
import sys

from . import __version__
from .config import file_problem, output_problem
from .errors import TorchinsError
from .rng import check_seed


def _check_out(path, flag: str = "--out", file: bool = False) -> None:
    """Refuse, before any work, an output path that something blocks (see `torchins.config.output_problem`)."""
    problem = None if path is None else output_problem(path, file)
    if problem:  # the whole path, however long: the user has to find it
        raise TorchinsError(f"{flag} = {str(path)!r}: expected {problem}")


def _run(args) -> int:
    from .study.run import run_scenario

    _check_out(args.out)
    executor = None
    if args.workers > 1:
        from .study import FuturesExecutor
        from .study.executor import process_pool

        executor = FuturesExecutor(process_pool(args.workers))
    written = []
    summary = run_scenario(args.config, out=args.out, n_runs=args.runs, seed=args.seed, device=args.device,
                           progress=not args.quiet, overrides=args.set, instances=args.instances,
                           executor=executor, overwrite=args.overwrite, force=args.force, written=written.append)
    print(summary)
    print(*written, file=sys.stderr)  # last, after the table, also with --quiet
    return 0


def _report(args) -> int:
    from .study import report
    from .study.run import report_files

    if pathlib.Path(args.dir).is_file():
        raise TorchinsError(f"{args.dir}: is a file: expected a study output folder (torchins run --out)")
    try:
        text = report(args.dir)
    except (KeyError, IndexError, TypeError, AttributeError, ZeroDivisionError) as e:
        # what the checks of torchins.study.integrity did not foresee: still one line naming the folder
        raise TorchinsError(f"{args.dir}: cannot report ({type(e).__name__}: {e}): expected a study folder "
                            "written by torchins run (rerunning the study into it repairs it)") from None
    print(text)
    print(f"wrote {args.dir.rstrip('/')}/: {', '.join(report_files(text))}", file=sys.stderr)
    return 0


def _calibrate(args) -> int:
    from .calibration.command import calibrate_command
    from .processes import parse_model
    from .recordings import SUFFIXES, is_name, options_from_cli, resolve

    if is_name(args.data) and not pathlib.Path(args.data).exists():
        resolve(args.data, "calibrate")  # a data set of the data folder
    else:
        problem = file_problem(pathlib.Path(args.data), f"a recording file ({', '.join(SUFFIXES)})")
        if problem:
            raise TorchinsError(f"{args.data}: {problem}")
    try:
        parse_model(args.model)
    except TorchinsError as e:
        raise TorchinsError(f"--model: {e}") from None
    check_seed(args.seed, "--seed")
    _check_out(args.out)
    summary = calibrate_command(args.data, freq=args.freq, model=args.model, method=args.method, out=args.out,
                                seed=args.seed, progress=not args.quiet, **options_from_cli(args))
    print(summary)
    return 0


def _tune(args) -> int:
    from .tuning import tune_command

    _check_out(args.out)
    print(tune_command(args.config, out=args.out, iterations=args.iterations, progress=not args.quiet,
                       overrides=args.set))
    return 0


def _bench(args) -> int:
    from .bench import format_table, planned_rows, run_bench
    from .progress import Progress

    bar = Progress("bench", planned_rows(quick=args.quick))

    def log(row):  # redrawn on a terminal, else a line every 10 s
        bar.update(bar.done + 1, f"{row['section']}: {row['case']} ({row['backend']})")

    _check_out(args.out, file=True)
    rows = run_bench(quick=args.quick, out=args.out, device=args.device, log=log)
    bar.close(f"{len(rows)} figures")
    print(format_table(rows))
    print(f"wrote {args.out}" if args.out else "wrote nothing (--out FILE.json saves the rows and the machine)",
          file=sys.stderr)
    return 0


def _budget(args) -> int:
    from .budget_command import budget_command

    out = pathlib.Path("torchins-out") / "budget" / pathlib.Path(str(args.config)).stem if args.out is None else \
        pathlib.Path(args.out)
    _check_out(out)
    budget, paths = budget_command(args.config, out, overrides=args.set, filter_name=args.filter,
                                   instance=args.instance)
    table = next((p for p in paths if p.suffix == ".md"), None)
    if table is not None:
        print(table.read_text(), end="")
    print(f"wrote {out}/: {', '.join(p.name for p in paths)}", file=sys.stderr)
    return 0


def _reference(args) -> int:
    from .files import write_text
    from .scenario import reference_markdown

    text = reference_markdown()
    if args.out is None:
        print(text, end="")
        return 0
    _check_out(args.out, file=True)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(out, text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _positive(cast):
    """An argparse type: `cast(text)`, finite and > 0 (>= 1 for integers)."""
    kind = "an integer" if cast is int else "a number"

    def convert(text: str):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{text} is not {'>= 1' if cast is int else 'a finite number > 0'}")
        return v

    return convert


class _Parser(argparse.ArgumentParser):
    """argparse's parser with its usage errors on one line, as every other error (exit status 2)."""

    def error(self, message: str):
        self.exit(2, f"torchins: error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="torchins",
        description="Monte-Carlo evaluation of inertial navigation systems and stochastic calibration of IMUs.",
    )
    p.add_argument("--version", action="version", version=f"torchins {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario or a study (instances x filter models), write its report",
                       description="Run a scenario or study file: validate it, run every cell the output folder "
                                   "does not hold yet (a rerun resumes), write report.md / report.html.")
    r.add_argument("config", nargs="?", default="quickstart",
                   help="YAML scenario file, or the name of a built-in scenario (default: quickstart)")
    r.add_argument("--out", default=None, help="output folder (default: torchins-out/<scenario name>)")
    r.add_argument("--runs", type=_positive(int), default=None, help="override the number of Monte-Carlo runs")
    r.add_argument("--instances", type=_positive(int), default=None,
                   help="run only K instances of a sweep, spread evenly over it")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the file, e.g. --set trajectory.duration=120 --set 'gnss.outages=[[30, 60]]' "
                        "(value parsed as YAML; repeatable)")
    r.add_argument("--seed", type=int, default=None, help="override the seed (an integer >= 0)")
    r.add_argument("--device", default=None, help="override the device (cpu, cuda, cuda:N, mps)")
    r.add_argument("--workers", type=_positive(int), default=1,
                   help="cells run in parallel on this many local processes (default 1)")
    r.add_argument("--overwrite", action="store_true",
                   help="discard results of another study found in the output folder (only the files it wrote)")
    r.add_argument("--force", action="store_true",
                   help="run even when the up-front memory or time estimate exceeds this machine")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=_run)

    rep = sub.add_parser("report", help="figures and summary tables of a study folder (Markdown and HTML)")
    rep.add_argument("dir", help="output folder of torchins run")
    rep.set_defaults(func=_report)

    c = sub.add_parser("calibrate", help="fit sensor noise models to a static recording (GMWM and/or AVLR)")
    c.add_argument("data", help="static recording: .csv with a header (gyro_x, ...) and a t column or --freq; .npz or "
                                ".mat with gyro/accel (N, 3) and freq; .npy (N, channels) with --freq; or the name "
                                "of a data set (e.g. adis16405_imu1)")
    c.add_argument("--freq", type=_positive(float), default=None,
                   help="sampling rate in Hz (default: read from the file)")
    c.add_argument("--model", default="WN + 2*AR1",
                   help="GMWM model structure fitted to each channel, e.g. 'WN + QN + RW' (default: 'WN + 2*AR1')")
    c.add_argument("--method", choices=["gmwm", "avlr", "both"], default="both",
                   help="GMWM fit of --model, automatic Allan-variance regression (white noise + random walk), or "
                        "both (default both)")
    c.add_argument("--out", default="torchins-out/calibration",
                   help="output folder (default: torchins-out/calibration)")
    c.add_argument("--seed", type=int, default=0, help="seed of the GMWM random starts (default 0)")
    from .recordings import add_cli_options

    add_cli_options(c)
    c.add_argument("--max-tau-c", default="recording", metavar="S|recording|none",
                   help="bound on fitted AR1 correlation times, in s; default 'recording': the recording's length "
                        "(beyond it a recording cannot tell them from a random walk); 'none': the fits as they are")
    c.add_argument("--quiet", action="store_true", help="no progress output")
    c.set_defaults(func=_calibrate)

    t = sub.add_parser("tune", help="(experimental) tune filter noise parameters through the EKF; needs a "
                                    "'tuning' section in the scenario file")
    t.add_argument("config", help="YAML scenario file with a tuning section")
    t.add_argument("--out", default=None, help="output folder (default: torchins-out/tune/<name>)")
    t.add_argument("--iterations", type=_positive(int), default=None, help="override tuning.iterations")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the file, e.g. --set tuning.lr=0.1 (value parsed as YAML; repeatable)")
    t.add_argument("--quiet", action="store_true", help="no progress output")
    t.set_defaults(func=_tune)

    i = sub.add_parser("info", help="what this installation runs on: version, compiled kernels and why not, random "
                                    "generator, threads, devices, data and cache folders")
    i.set_defaults(func=_info)

    b = sub.add_parser("bench", help="benchmark suite: filter throughput (replicate-steps/s) against the NumPy "
                                     "reference, noise generation, calibration, a study cell",
                       description="Time the Monte-Carlo filter over batch sizes, state counts, dtypes and "
                                   "backends, the NumPy reference filter, noise sampling, calibration and one "
                                   "paper cell end to end; print the table (a few minutes; --quick: under 30 s).")
    b.add_argument("--quick", action="store_true", help="reduced grid: B in {64, 1024}, 24 states, float64")
    b.add_argument("--device", default="cpu", help="device of the torch computations (cpu, cuda); default cpu")
    b.add_argument("--out", default=None, metavar="FILE.json", help="also save the rows and the machine as JSON")
    b.set_defaults(func=_bench)

    bu = sub.add_parser("budget", help="error budget: each noise source's share of the navigation error variance "
                                       "over time, by linear covariance analysis (no replicates; seconds)",
                        description="Split the covariance of the navigation errors of a scenario's filter into the "
                                    "contributions of each error source (each process of each sensor axis, GNSS "
                                    "noise, initial uncertainty) along the reference trajectory; write stacked-area "
                                    "figures, a table of shares before, in and after the first outage, and arrays.")
    bu.add_argument("config", help="scenario file or built-in scenario name")
    bu.add_argument("--out", default=None, help="output folder (default: torchins-out/budget/<config name>)")
    bu.add_argument("--filter", default=None, help="filter of the file (default the first; 'truth': the instance's "
                                                   "true model)")
    bu.add_argument("--instance", type=int, default=None, help="instance (default the first selected)")
    bu.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the file (value parsed as YAML; repeatable)")
    bu.set_defaults(func=_budget)

    ref = sub.add_parser("reference", help="the reference of scenario files: every key of every section, its type, "
                                           "default, unit and meaning (Markdown, generated from the schema)",
                         description="Print the scenario file reference (Markdown), generated from the schema that "
                                     "validates the files; --out writes it, e.g. --out docs/scenario_reference.md.")
    ref.add_argument("--out", default=None, metavar="FILE.md", help="write the reference to this file instead of "
                                                                    "printing it")
    ref.set_defaults(func=_reference)
    return p


def info_lines() -> list[str]:
    """`torchins info`: one "key: value" line per fact of this installation."""
    import platform

    import torch

    from . import native
    from .data import data_dir
    from .native import cache
    from .scenario import random_generator

    def attempt(fn):
        try:
            return str(fn())
        except TorchinsError as e:
            return f"none ({e})"

    why = native.unavailable()
    cuda = torch.cuda.device_count() if torch.cuda.is_available() else 0
    mps = getattr(torch.backends, "mps", None)
    devices = ["cpu"] + [f"cuda:{k} ({torch.cuda.get_device_name(k)})" for k in range(cuda)] + (
        ["mps"] if mps is not None and mps.is_available() else [])
    return [
        f"torchins: {__version__} (torch {torch.__version__}, Python {platform.python_version()}, "
        f"{platform.machine()})",
        "CPU backend: " + (f"compiled kernels (native): {native.origin()}" if why is None else
                           f"torch filter; compiled kernels unavailable: {why}"),
        f"random generator: {random_generator('cpu')} (the same draws on every device and backend)",
        f"threads: {torch.get_num_threads()} intra-op (torch), {os.cpu_count()} CPU cores",
        f"devices: {', '.join(devices)}",
        f"data folder: {attempt(data_dir)}",
        f"kernel cache folder: {attempt(cache.cache_dir)}",
    ]


def _info(args) -> int:
    print("\n".join(info_lines()))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except TorchinsError as e:
        print(f"torchins: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output that cannot be written: read-only, full disk, a file in the way
        where = f"{e.filename}: " if e.filename else ""
        print(f"torchins: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except MemoryError as e:
        print(f"torchins: error: out of memory{f' ({e})' if str(e) else ''}: expected a smaller run (n_runs, "
              "trajectory duration or freq, chunk_size)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        resume = " (finished cells are saved; rerun to resume)" if args.command == "run" else ""
        print(f"torchins: interrupted{resume}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # python -m torchins.cli
    raise SystemExit(main())
