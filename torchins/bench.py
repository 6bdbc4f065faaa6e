"""Benchmark suite: throughput of the Monte-Carlo filter, noise generation, calibration and a study cell.

    torchins bench [--quick] [--device cpu|cuda] [--out bench.json]

    from torchins.bench import format_table, run_bench
    rows = run_bench(quick=True)          # a list of dicts (columns below); rows.machine describes the machine
    print(format_table(rows))

Sections (one row each case):

- filter: `monte_carlo` for B replicates in {1, 64, 256, 1024, 4096}, error states 15 (gyro WN + RW, accel
  WN + RW per axis) and 24 (gyro WN + 2 AR1, accel WN + 3 AR1 per axis), float64 and float32, each backend
  that `monte_carlo` offers ("torch", and "native" where the engine has it; a backend that cannot run a case
  leaves a row saying why). Throughput in replicate-steps/s (replicates x IMU steps / wall s), filter and
  outputs included. The truth noise is read from a recording sampled once from the same model (`StaticNoise`),
  so the cell times the filter: the model sampler works in blocks of 4096 samples per replicate, a fixed cost
  that a 1 s cell cannot amortise (the noise section measures it).
- noise: output samples/s of a 3-axis WN + 3 AR1 + RW model (`SensorModel.sample`), whole 4096-sample blocks.
- calibration: Haar wavelet variance of 1e6 x 6 samples; GMWM fit of WN + 2 AR1 to the WV of 2^20 samples.
- scenario: one paper cell end to end (GMWM fit to a synthetic 10 min static recording, Monte-Carlo of the
  fitted filter along a figure-eight with a GNSS outage, summary statistics), through
  `torchins.study.pipeline.run_cell`; throughput: replicate-steps of the Monte-Carlo over the cell's wall time.

Each timed case grows its size (IMU steps, samples) from a short warm-up until one run takes about `target_s`,
then reports the minimum of `repeats` runs at that size. Rows (dicts, JSON-ready): section, case, backend, B,
states, dtype, device, size (IMU steps per replicate, or samples per series), repeats, seconds (best run, s),
throughput, unit, note (why a row has no figure, or what it measured besides).

One module, just over 500 lines, because it is one suite: every section times its cases with the same runner,
growing sizes and best-of-repeats rule, into the rows the table and the JSON file share.
"""
from __future__ import annotations

__all__ = ["BATCHES", "BenchRows", "COLUMNS", "DTYPES", "FREQ", "GRID_KEYS", "NOISE_MODEL", "NOTE_WIDTH", "RECORDING",
           "SECTIONS", "STATES", "STEP_UNIT", "TABLE", "backends", "check_result", "filter_model", "format_table",
           "gnss", "imu_steps", "machine_info", "paper_cell", "planned_rows", "recorded_noise", "run_bench",
           "run_filter", "save_json", "scaled_timing", "trajectory"]

import datetime
import json
import math
import os
import pathlib
import platform
import time
from typing import Callable, Sequence

import numpy as np
import torch

from .errors import TorchinsError, bad_input
from .files import write_text

COLUMNS = ("section", "case", "backend", "B", "states", "dtype", "device", "size", "repeats", "seconds",
           "throughput", "unit", "note")
BATCHES = (1, 64, 256, 1024, 4096)
STATES = (15, 24)
DTYPES = ("float64", "float32")
FREQ = 100.0  # Hz, IMU rate of every benchmark trajectory
RECORDING = 2**18  # samples of the noise recording the filter cases read (the cap on their IMU steps)
SECTIONS = ("filter", "noise", "calibration", "scenario")
STEP_UNIT = "replicate-steps/s"
_DTYPES = {"float64": torch.float64, "float32": torch.float32}


# ------------------------------------------------------------------------------------------ workloads
def _gauss_markov(tau_c: float, sd: float):
    """AR1 at FREQ with correlation time tau_c (s) and stationary standard deviation sd (sensor unit)."""
    from .processes import AR1

    phi = math.exp(-1.0 / (tau_c * FREQ))
    return AR1(phi, sd * sd * (1 - phi * phi))


def filter_model(states: int):
    """The benchmark `ImuModel` with `states` error states in all: 15 (WN + RW on both sensors) or 24 (gyro
    WN + 2 AR1, accel WN + 3 AR1); per-sample parameters at 100 Hz, rad/s and m/s^2."""
    from .processes import RW, WN
    from .statespace import ImuModel

    if states == 15:
        return ImuModel(gyro=WN(1e-6) + RW(1e-14), accel=WN(1e-4) + RW(1e-10))
    if states == 24:
        return ImuModel(gyro=WN(1e-6) + _gauss_markov(5.0, 5e-5) + _gauss_markov(200.0, 1e-4),
                        accel=WN(1e-4) + _gauss_markov(10.0, 2e-3) + _gauss_markov(100.0, 5e-3)
                        + _gauss_markov(1000.0, 5e-3))
    raise bad_input("torchins.bench", "states", states, f"one of {STATES}")


def recorded_noise(model, n_samples: int = RECORDING, seed: int = 0):
    """A `StaticNoise` of `n_samples` samples at FREQ drawn once from `model` (an `ImuModel`): gyro and accel
    (n_samples, 3) in rad/s and m/s^2; its windows are the truth noise of the filter cases."""
    from .noise import StaticNoise

    gyro = model.gyro.sample(1, n_samples, seed=seed, tag="bench/gyro")[0]
    accel = model.accel.sample(1, n_samples, seed=seed, tag="bench/accel")[0]
    return StaticNoise(gyro, accel, FREQ, remove_mean=False, name="bench")


def trajectory(steps: int):
    """Figure-eight at FREQ with exactly `steps` IMU steps (steps + 2 samples: the noise-free IMU is a second
    difference of the positions)."""
    from .generators import figure_eight

    return figure_eight(duration=(steps + 1) / FREQ, freq=FREQ)


def imu_steps(traj) -> int:
    return len(traj) - 2


def backends() -> tuple:
    """Backends `monte_carlo` takes: "torch", "native" and "shared-gain" (the native filter's covariance-analysis
    mode)."""
    return ("torch", "native", "shared-gain")


def gnss():
    from .aiding import GNSS

    return GNSS(rate=1.0)


def run_filter(traj, truth, model, B: int, dtype: str, device: str, backend: str | None, **engine):
    """One `monte_carlo` call of the filter cases (seed 0, 1 Hz GNSS and outputs); `engine`: chunk_size,
    workers (omitted when None: the engine's defaults)."""
    from .montecarlo import monte_carlo
    from .options import RunOptions

    kw = {k: v for k, v in engine.items() if v is not None}
    if backend == "shared-gain":
        kw.update(backend="native", shared_gain=True)
    elif backend is not None:
        kw["backend"] = backend
    return monte_carlo(traj, truth=truth, filter_model=model, aiding=gnss(), n_runs=B, seed=0,
                       options=RunOptions(device=device, dtype=_DTYPES[dtype], **kw))


# ------------------------------------------------------------------------------------------ timing
def _sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def _timed(fn: Callable, device: str) -> float:
    _sync(device)
    t0 = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - t0


def scaled_timing(run: Callable[[int], float], n0: int, n_max: int, target_s: float, repeats: int,
                  quantum: int = 1) -> tuple[int, float]:
    """(size n, best seconds) of `run(n)` -> seconds: one discarded warm-up at n0, then n grows (in multiples
    of `quantum`, at most n_max) until a run takes at least target_s / 2; the best of `repeats` runs at n."""
    def fit(n):
        return max(quantum, min(n_max, -(-int(n) // quantum) * quantum))

    n = fit(n0)
    run(n)  # first-use costs (allocations, caches, a kernel build) stay out of the figures
    t = run(n)
    while t < target_s / 2 and n < n_max:
        n = fit(max(2 * n, n * target_s / max(t, 1e-6)))
        t = run(n)
    return n, min([t] + [run(n) for _ in range(repeats - 1)])


def _row(section: str, case: str, **kw) -> dict:
    row = dict.fromkeys(COLUMNS)
    row.update(section=section, case=case, note="")
    for k, v in kw.items():
        if k not in row:
            raise KeyError(k)
        row[k] = v
    return row


# ------------------------------------------------------------------------------------------ sections
class _Runner:
    """State shared by the sections of one `run_bench` call."""

    def __init__(self, device, target_s, repeats, engine, log):
        self.device, self.target_s, self.repeats, self.engine, self.log = device, target_s, repeats, engine, log
        self._noise: dict = {}
        self._traj: dict = {}

    def noise(self, states):
        if states not in self._noise:
            self._noise[states] = recorded_noise(filter_model(states))
        return self._noise[states]

    def traj(self, steps):
        if steps not in self._traj:
            self._traj = {steps: trajectory(steps)}  # keep one: long trajectories are large
        return self._traj[steps]

    def filter_time(self, fn_of_traj, B: int, states: int) -> tuple[int, float]:
        """(steps, best s) of fn_of_traj(traj), which must return a `MonteCarloResult` of B runs."""
        def run(steps):
            traj, res = self.traj(steps), {}
            t = _timed(lambda: res.setdefault("r", fn_of_traj(traj)), self.device)
            check_result(res["r"], B, states)
            return t

        return scaled_timing(run, 20, RECORDING - 1, self.target_s, self.repeats)


def check_result(r, B: int, states: int) -> None:
    """Raise unless `r` (a `MonteCarloResult`) has B runs, `states` error states and a finite covariance."""
    if r.position_error.shape[0] != B or 9 + r.sensor_states.shape[-1] != states:
        raise TorchinsError(f"torchins.bench: got {r.position_error.shape[0]} runs of {9 + r.sensor_states.shape[-1]} "
                            f"states: expected {B} runs of {states}")
    if not bool(torch.isfinite(r.covariance).all()):
        raise TorchinsError("torchins.bench: non-finite covariance in a benchmark result: expected a finite filter")


def _filter_rows(rn: _Runner, batches, states_list, dtypes, backend_list) -> list[dict]:
    rows = []
    for states in states_list:
        model, truth = filter_model(states), rn.noise(states)
        for dtype in dtypes:
            for backend in backend_list:
                for B in batches:
                    base = dict(backend=backend or "torch", B=B, states=states, dtype=dtype, device=rn.device,
                                unit=STEP_UNIT)
                    case = f"B={B}, {states} states, {dtype}"
                    try:
                        steps, best = rn.filter_time(
                            lambda tr, truth=truth, model=model, B=B, dtype=dtype, backend=backend: run_filter(
                                tr, truth, model, B, dtype, rn.device, backend, **rn.engine), B, states)
                    except TorchinsError as e:
                        if backend not in ("native", "shared-gain") or "unavailable" not in str(e):
                            raise
                        # every B of this (states, dtype) is out of the native filter's reach alike
                        why = str(e).split("unavailable: ", 1)[-1]
                        rows.append(_row("filter", f"{states} states, {dtype}", **dict(base, B=None, unit=None),
                                         note=f"skipped: {why}"))
                        rn.log(rows[-1])
                        break
                    rate = B * steps / best
                    rows.append(_row("filter", case, **base, size=steps, repeats=rn.repeats, seconds=best,
                                     throughput=rate))
                    rn.log(rows[-1])
    return rows


NOISE_MODEL = "WN(sigma2=1e-6) + AR1(phi=0.3, sigma2=1e-8) + AR1(phi=0.99, sigma2=1e-9) + " \
              "AR1(phi=0.99999, sigma2=1e-12) + RW(gamma2=1e-14)"


def _noise_rows(rn: _Runner, batches) -> list[dict]:
    from .processes import BLOCK, SensorModel, parse_model

    model = SensorModel(parse_model(NOISE_MODEL))
    rows = []
    for B in batches:
        def run(T, B=B):
            return _timed(lambda: model.sample(B, T, seed=0, tag="bench", device=rn.device), rn.device)

        # at most 2^22 samples per series (100 MB of output at B = 1)
        T, best = scaled_timing(run, BLOCK, max(BLOCK, 2**22 // B), rn.target_s, rn.repeats, quantum=BLOCK)
        rows.append(_row("noise", f"B={B}, 3-axis WN + 3 AR1 + RW", backend="torch", B=B,
                         dtype="float64", device=rn.device, size=T, repeats=rn.repeats, seconds=best,
                         throughput=3 * B * T / best, unit="samples/s"))
        rn.log(rows[-1])
    return rows


def _best_of(fn: Callable, rn: _Runner) -> float:
    fn()  # warm-up
    return min(_timed(fn, rn.device) for _ in range(rn.repeats))


def _calibration_rows(rn: _Runner, wv_samples: int, gmwm_samples: int) -> list[dict]:
    from .calibration import gmwm, wavelet_variance
    from .processes import parse_model

    g = torch.Generator().manual_seed(0)
    x = torch.randn(6, wv_samples, generator=g, dtype=torch.float64).to(rn.device)  # (6, T) unit white noise
    t_wv = _best_of(lambda: wavelet_variance(x, FREQ), rn)
    rows = [_row("calibration", f"Haar WV of {wv_samples:,} x 6 samples", backend="torch", B=6, dtype="float64",
                 device=rn.device, size=wv_samples, repeats=rn.repeats, seconds=t_wv,
                 throughput=6 * wv_samples / t_wv, unit="samples/s")]
    rn.log(rows[-1])
    # the fit is a few dozen small problems: it stays on the CPU whatever the device
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.98, sigma2=4e-7) + AR1(phi=0.9995, sigma2=1e-8)")
    wv = wavelet_variance(true.sample(1, gmwm_samples, seed=3), FREQ)
    t_fit = _best_of(lambda: gmwm(wv, "WN + 2*AR1"), rn)
    rows.append(_row("calibration", f"GMWM fit of WN + 2 AR1 (WV of 2^{int(math.log2(gmwm_samples))} samples)",
                     backend="torch", B=1, dtype="float64", device="cpu", size=gmwm_samples, repeats=rn.repeats,
                     seconds=t_fit, throughput=1.0 / t_fit, unit="fits/s"))
    rn.log(rows[-1])
    return rows


def paper_cell(n_runs: int, duration: float, seed: int, device: str = "cpu"):
    """A validated paper-style `Scenario`: truth gyro WN + GM(tau_c = 10 s), accel WN (the paper's model 1,
    small set); a GMWM filter fitted to a 10 min synthetic static recording; `n_runs` replicates along a
    `duration` s figure-eight with 1 Hz GNSS and an outage over its second half's first 60%."""
    from .scenario import build_scenario

    out0 = duration / 2
    data = dict(name="bench-paper-cell", seed=seed, n_runs=n_runs, device=device,
                trajectory=dict(generator="figure_eight", duration=duration, freq=FREQ),
                gnss=dict(rate=1, sigma_h=1.0, sigma_v=2.0, outages=[[out0, out0 + 0.3 * duration]]),
                truth=dict(gyro="WN(sigma2=1e-12) + GM(tau_c=10, variance=5e-9)", accel="WN(sigma2=2.5e-9)"),
                calibration=dict(methods=["gmwm"], duration=600, gmwm=dict(gyro="WN + AR1", accel="WN")))
    return build_scenario(data, "bench-paper-cell.yaml")


def _scenario_rows(rn: _Runner, n_runs: int, duration: float) -> list[dict]:
    """One paper cell, seed 0 (GMWM's cost depends on the recording: a fixed seed keeps runs comparable); after
    the warm-up run the cell's synthetic recording and its WV/AV come from the study's per-instance cache, as
    for every filter of an instance but the first, so the timed runs are the GMWM fit and the Monte-Carlo."""
    from .study.pipeline import run_cell

    sc = paper_cell(n_runs, duration, 0, rn.device)
    run_cell(sc, 0, "GMWM")  # warm-up
    best = None
    for _ in range(rn.repeats):
        t0 = time.perf_counter()
        _, meta, res = run_cell(sc, 0, "GMWM")
        wall = time.perf_counter() - t0
        if best is None or wall < best[0]:
            best = (wall, meta, res)
    wall, meta, res = best
    steps = imu_steps(sc.trajectory)
    ran = res.metadata.get("config", {}).get("backend", "torch")
    w = meta["wall_s"]
    rows = [_row("scenario", f"paper cell: GMWM fit + {n_runs} runs x {duration:g} s", backend=ran, B=n_runs,
                 states=9 + res.sensor_states.shape[-1], dtype="float64", device=rn.device, size=steps,
                 repeats=rn.repeats, seconds=wall, throughput=n_runs * steps / wall, unit=STEP_UNIT,
                 note=f"GMWM fit {w['calibration']:.3g} s, Monte-Carlo {w['monte_carlo']:.3g} s")]
    rn.log(rows[-1])
    return rows


# ------------------------------------------------------------------------------------------ entry points
def machine_info(device: str = "cpu") -> dict:
    """What the figures depend on: CPU model, logical cores, versions, torch threads, device, date."""
    from . import __version__

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    info = dict(date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"), cpu=cpu,
                logical_cores=os.cpu_count(), platform=platform.platform(), python=platform.python_version(),
                torchins=__version__, torch=torch.__version__, numpy=np.__version__,
                torch_threads=torch.get_num_threads(), device=str(device), cuda_device=None,
                backends=[b or "torch" for b in backends()])
    if hasattr(os, "getloadavg"):
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    if torch.device(device).type == "cuda":
        info["cuda_device"] = torch.cuda.get_device_name(torch.device(device))
    return info


class BenchRows(list):
    """The rows of `run_bench` (a list of dicts, `COLUMNS`); `machine` is the `machine_info` of the run."""

    def __init__(self, rows=(), machine: dict | None = None):
        super().__init__(rows)
        self.machine = dict(machine or {})


GRID_KEYS = ("batches", "states", "dtypes", "noise_batches", "wv_samples", "gmwm_samples", "paper_runs",
             "paper_duration", "sections")


def _grid(quick: bool, override: dict | None) -> dict:
    grid = dict(batches=BATCHES, states=STATES, dtypes=DTYPES, noise_batches=(1, 256), wv_samples=10**6,
                gmwm_samples=2**20, paper_runs=32, paper_duration=60.0, sections=SECTIONS)
    if quick:
        grid.update(batches=(64, 1024), states=(24,), dtypes=("float64",), noise_batches=(256,), paper_runs=8,
                    paper_duration=20.0)
    for k, v in (override or {}).items():
        if k not in GRID_KEYS:
            raise bad_input("run_bench", "_grid_override", k, f"keys among {GRID_KEYS}")
        grid[k] = v
    return grid


def _bench_device(device) -> torch.device:
    """The torch device of `device` ("cpu", "cuda", "cuda:N"), named as the CLI flag in errors."""
    def bad(expected: str):
        return bad_input("bench", "--device (device in Python)", device, expected)

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda") or (dev.type == "cpu" and dev.index is not None):
        raise bad("cpu, cuda or cuda:N (N: the index of a CUDA device)")
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise bad("cpu: torch sees no CUDA device here")
        if dev.index is not None and dev.index >= count:
            raise bad(f"cpu, cuda or cuda:0 to cuda:{count - 1} ({count} CUDA device(s) here)")
    return dev


def run_bench(quick: bool = False, out=None, device: str = "cpu", target_s: float | None = None,
              repeats: int | None = None, chunk_size: int | None = None, workers: int | None = None,
              log: Callable[[dict], None] | None = None, _grid_override: dict | None = None) -> BenchRows:
    """Run the benchmark suite (module docstring) and return its rows; `out`: also save them as JSON there
    ({"machine": machine_info, "rows": rows}).

    quick: B in {64, 1024}, 24 states, float64 only, shorter cells (under 30 s on 2 cores). device: "cpu" or
    "cuda[:N]". target_s: seconds one timed run aims at (default 1, quick
    0.4); repeats: runs per figure, the best reported (default 3, quick 2). chunk_size, workers: passed to
    `monte_carlo` (default: the engine's). log: called with each row as it is measured.
    """
    dev = _bench_device(device)
    target_s = (0.4 if quick else 1.0) if target_s is None else float(target_s)
    repeats = (2 if quick else 3) if repeats is None else repeats
    if not (math.isfinite(target_s) and target_s > 0):
        raise bad_input("run_bench", "target_s", target_s, "a duration in s > 0")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise bad_input("run_bench", "repeats", repeats, "an integer >= 1")
    grid = _grid(quick, _grid_override)
    rows = BenchRows(machine=machine_info(str(dev)))
    rows.machine.update(quick=bool(quick), target_s=target_s, repeats=repeats, chunk_size=chunk_size,
                        workers=workers)
    rn = _Runner(str(dev), target_s, repeats, dict(chunk_size=chunk_size, workers=workers), log or (lambda r: None))
    sections = grid["sections"]
    if "filter" in sections:
        rows += _filter_rows(rn, grid["batches"], grid["states"], grid["dtypes"], backends())
    if "noise" in sections:
        rows += _noise_rows(rn, grid["noise_batches"])
    if "calibration" in sections:
        rows += _calibration_rows(rn, grid["wv_samples"], grid["gmwm_samples"])
    if "scenario" in sections:
        rows += _scenario_rows(rn, grid["paper_runs"], grid["paper_duration"])
    if out is not None:
        save_json(out, rows)
    return rows


def planned_rows(quick: bool = False, _grid_override: dict | None = None) -> int:
    """How many rows `run_bench` measures with these arguments (it calls `log` once per row): the total of its
    progress. Filter: one per (states, dtype, backend, B), skipped ones included;
    noise: one per batch size; calibration: the wavelet variance and the GMWM fit; scenario: one cell."""
    grid = _grid(quick, _grid_override)
    counts = {"filter": len(grid["states"]) * len(grid["dtypes"]) * len(backends()) * len(grid["batches"]),
              "noise": len(grid["noise_batches"]), "calibration": 2, "scenario": 1}
    return sum(n for section, n in counts.items() if section in grid["sections"])


def save_json(path, rows: BenchRows) -> pathlib.Path:
    path = pathlib.Path(path)
    if path.parent != pathlib.Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, json.dumps(dict(machine=getattr(rows, "machine", {}), rows=list(rows)), indent=1) + "\n")


def _si(x: float | None) -> str:
    if x is None:
        return ""
    for scale, suffix in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}"
    return f"{x:.3g}"


TABLE = (("section", "section"), ("case", "case"), ("backend", "backend"), ("size", "size"),
         ("seconds", "best s"), ("throughput", "throughput"), ("unit", "unit"), ("note", "note"))


NOTE_WIDTH = 100  # characters of a note in the table (the JSON keeps it whole)


def _cell(row: dict, key: str) -> str:
    v = row.get(key)
    if v is None:
        return ""
    if key == "throughput":
        return _si(v)
    if key == "seconds":
        return f"{v:.3g}"
    text = " ".join(str(v).split())  # one line: a compiler's message can span many
    return text if len(text) <= NOTE_WIDTH else text[: NOTE_WIDTH - 3] + "..."


def format_table(rows: Sequence[dict], machine: dict | None = None) -> str:
    """The rows as a plain-text table under a header describing the machine (`machine_info`)."""
    machine = getattr(rows, "machine", {}) if machine is None else machine
    lines = []
    if machine:
        lines += [f"torchins bench, {machine.get('date', '')}",
                  f"cpu: {machine.get('cpu')}, {machine.get('logical_cores')} logical cores"
                  + (f", load average {machine['load_average']}" if machine.get("load_average") else ""),
                  f"torchins {machine.get('torchins')}, torch {machine.get('torch')}, numpy {machine.get('numpy')}, "
                  f"python {machine.get('python')}, torch threads {machine.get('torch_threads')}",
                  f"device: {machine.get('device')}"
                  + (f" ({machine['cuda_device']})" if machine.get("cuda_device") else "")
                  + f", backends: {', '.join(machine.get('backends', []))}"]
        if "repeats" in machine:
            lines.append(f"each figure: the best of {machine['repeats']} runs sized to ~{machine['target_s']:g} s; "
                         f"monte_carlo chunk_size {machine.get('chunk_size') or 'default'}, "
                         f"workers {machine.get('workers') or 'default (one per core)'}")
        lines.append("")
    head = [h for _, h in TABLE]
    body = [[_cell(r, k) for k, _ in TABLE] for r in rows]
    width = [max([len(h)] + [len(b[i]) for b in body]) for i, h in enumerate(head)]
    right = {"size", "best s", "throughput"}

    def line(cells):
        return "  ".join(c.rjust(w) if h in right else c.ljust(w) for c, w, h in zip(cells, width, head)).rstrip()

    lines += [line(head), line(["-" * w for w in width])] + [line(b) for b in body]
    return "\n".join(lines)
