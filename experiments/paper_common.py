"""Shared driver of the paper's studies (sections V-VI): run a study config, then write `results.md` putting
each claim of the paper next to what was measured, with the figures and the wall time.

Each `paper_*.py` script is `run_experiment(<config>, <claims function>)`. Defaults are the full size of the
config (N = 500 runs, all instances, the whole 600 s flight); `--runs`, `--instances` and `--segment START
DURATION` (s of the flight, the outage must stay inside) reduce it. Outputs go to `experiments/<name>/`:
results.md and the figures; the study folder itself (cells, report) to `--store` (default
`experiments/<name>/study`), where a rerun resumes.
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import platform
import shutil
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # runnable from a checkout without installing

from torchins.cli import main as torchins_main  # noqa: E402
from torchins.study.report import FIGURES, cell_stats, load_study, relative_stats, windows  # noqa: E402


def parse(argv, name: str):
    p = argparse.ArgumentParser(description=f"Reproduce the paper's study {name} (defaults: full size).")
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs per cell (config: 500)")
    p.add_argument("--instances", type=int, default=None, help="instances, spread over the sweep (config: all)")
    p.add_argument("--segment", type=float, nargs=2, metavar=("START", "DURATION"), default=None,
                   help="fly only this part of the flight (s); the outage [300, 360) s must lie inside")
    p.add_argument("--store", default=None, help=f"study folder (default experiments/{name}/study)")
    p.add_argument("--out", default=None, help=f"results folder (default experiments/{name})")
    return p.parse_args(argv)


def run_experiment(config: str, claims, argv=None, compare_with: str | None = None, name: str | None = None) -> int:
    """Run `configs/<config>.yaml` at the requested size and write `experiments/<name>/results.md` (name:
    default the config's); `claims(data, extra)` returns rows (claim, measured, verdict); `compare_with` names
    another experiment whose store `extra` loads (None when it has not run)."""
    name = name or config
    args = parse(argv, name)
    out = pathlib.Path(args.out or HERE / name)
    store = pathlib.Path(args.store or out / "study")
    cli = ["run", config, "--out", str(store)]
    if args.runs:
        cli += ["--runs", str(args.runs)]
    if args.instances:
        cli += ["--instances", str(args.instances)]
    if args.segment:
        cli += ["--set", f"trajectory.start={args.segment[0]:g}", "--set", f"trajectory.duration={args.segment[1]:g}"]
    t0 = time.perf_counter()
    code = torchins_main(cli)
    wall = time.perf_counter() - t0
    if code != 0:
        return code
    data = load_study(store)
    out.mkdir(parents=True, exist_ok=True)
    figures = [f for f in FIGURES if (store / f).is_file()]
    for f in figures:
        shutil.copyfile(store / f, out / f)
    extra = None
    if compare_with:
        other = HERE / compare_with / "study"
        extra = load_study(other) if (other / "study.json").is_file() else None
    rows = claims(data, extra)
    script = f"python experiments/{pathlib.Path(sys.argv[0]).name} " + " ".join(sys.argv[1:] if argv is None else argv)
    write_results(out, data, script.strip(), wall, rows, figures, store)
    print(f"wrote {out / 'results.md'} ({wall:.0f} s)")
    return 0


def _torch_version() -> str:
    import torch

    return torch.__version__


def write_results(out, data, cli, wall, rows, figures, store):
    st = data.study
    traj = st["trajectory"]
    n_inst = len(st["instances"])
    size = (f"N = {st['n_runs']} runs per cell, {len(data.instances)} of {n_inst} instance(s), filters "
            f"{', '.join(data.filters)}, flight {traj['t0']:g}-{traj['t1']:g} s of {traj['name']} at "
            f"{traj['freq']:g} Hz, GNSS outage(s) {st['outages']} s")
    cal = st.get("calibration") or {}
    if cal.get("static"):
        size += f", calibration recording {cal['static']} ({cal['n_samples'] / traj['freq']:g} s)"
    elif cal:
        size += f", synthetic calibration recording of {cal['n_samples'] / traj['freq']:g} s per instance"
    full = st["n_runs"] >= 500 and len(data.instances) == n_inst and traj["t1"] - traj["t0"] >= 599
    paper = "N = 500, 12 instances, a 40 min flight" if data.is_sweep else "N = 500, a 40 min flight"
    lines = [
        f"# {st['name']}: paper claims against measurements",
        "",
        f"Size: {size}." + ("" if full else f" **Reduced size** (the paper: {paper}; the configs: N = 500, all "
                                               "instances, the whole 600 s flight); rerun the script without "
                                               "options for the full size."),
        f"Command: `{cli}`. Wall time of the study: {sum(m['wall_s']['total'] for m in data.cells.values()):.0f} s "
        f"for its {len(data.cells)} cells (this invocation: {wall:.0f} s; a rerun reuses finished cells), on "
        f"{os.cpu_count()} CPU cores ({platform.machine()}, shared with other work), torch {_torch_version()}, "
        f"Python {platform.python_version()}. Study digest {st['digest']}.",
        "",
        "| paper's claim | measured here | verdict |",
        "|---|---|---|",
    ]
    lines += [f"| {c} | {m} | {v} |" for c, m, v in rows]
    lines += ["", "Relative errors are mean errors (over runs and the 3 axes) of AVLR divided by those of GMWM on "
              "the same noise realisations; windows: GNSS = epochs outside the outage, outage = the 60 s without "
              "GNSS, after = the 60 s after it. Coverage error = empirical coverage of the filter's 70% ellipsoid "
              f"minus 70% (negative = over-confident); at N = {st['n_runs']} the Monte-Carlo band is "
              f"+-{196 * math.sqrt(0.21 / st['n_runs']):.1f} points.", ""]
    for f in figures:
        lines += [f"![{f}]({f})", ""]
    report = (store / "report.md").read_text()
    body = report.split("## Tables", 1)[-1] if "## Tables" in report else report.split("## Summary", 1)[-1]
    lines += ["## Tables of the study report", body.strip(), ""]
    (out / "results.md").write_text("\n".join(lines))


# ------------------------------------------------------------------------------------------------ measurements
def pct(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.0f}%"


def pts(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:+.1f} pts"


def rel_rows(data):
    return relative_stats(data, "AVLR", "GMWM")


def coverage_rows(data, f: str):
    return [(data.param(i), cell_stats(data, data.cell(i, f))) for i in data.instances if data.cell(i, f)]


def band_share(data, f: str) -> float:
    """Share of (instance, epoch) pairs whose coverage of filter f lies inside the Monte-Carlo band."""
    import numpy as np

    cov = data.stack(f, "coverage")
    lo, hi = data.arrays(next(iter(data.cells)))["coverage_band"]
    return float(np.mean((cov >= lo) & (cov <= hi)))


def _similar(rows) -> tuple[float, float]:
    import numpy as np

    pos = np.mean([r["pos_GNSS_mean"] for r in rows] + [r["pos_outage_mean"] for r in rows])
    att = np.mean([r["att_GNSS_mean"] for r in rows] + [r["att_outage_mean"] for r in rows])
    return pos, att


def sweep_claims(data, extra, peak_claim: str, small: bool = False, model1: bool = True):
    """Rows of the model-1 (`model1`) and model-2 sweeps; `extra`: the other model-1 set, if it has run.
    Verdict "agrees" on similarity means both ratios within 15% of 100%."""
    import numpy as np

    rows = rel_rows(data)
    axis = data.study["axis"]
    ends = [rows[-1]] if model1 else [rows[0], rows[-1]]
    pos, att = _similar(ends)
    claim = ("For long correlation times (WV ~ WN + RW) GMWM and AVLR perform similarly." if model1 else
             "AVLR matches GMWM only when both correlation times are small or both are large.")
    at = ", ".join(f"{r['param']:.3g}" for r in ends)
    out = [(claim,
            f"{axis} = {at}: AVLR/GMWM position {pct(pos)}, orientation {pct(att)} (mean of the GNSS and outage "
            "windows)",
            "agrees" if abs(pos - 100) < 15 and abs(att - 100) < 15 else "differs")]
    mid = rows[1:-1] or rows  # intermediate correlation times: neither end of the sweep
    k_pos = max(mid, key=lambda r: r["pos_max"])
    k_att = max(mid, key=lambda r: r["att_max"])
    top_pos, top_att = max(rows, key=lambda r: r["pos_max"]), max(rows, key=lambda r: r["att_max"])
    out.append((peak_claim,
                f"intermediate {axis}: max AVLR/GMWM position {pct(k_pos['pos_max'])} ({axis} = {k_pos['param']:.3g}), "
                f"orientation {pct(k_att['att_max'])} ({axis} = {k_att['param']:.3g}); over all instances: "
                f"{pct(top_pos['pos_max'])} ({top_pos['param']:.3g}), {pct(top_att['att_max'])} ({top_att['param']:.3g})",
                "agrees (AVLR worse)" if k_pos["pos_max"] > 110 and k_att["att_max"] > 110
                else "partly" if max(k_pos["pos_max"], k_att["att_max"]) > 110 else "differs"))
    g = np.nanmean([r["pos_GNSS_mean"] for r in rows])
    o = np.nanmean([r["pos_outage_mean"] for r in rows])
    a = np.nanmean([r["pos_after_mean"] for r in rows])
    ga = np.nanmean([r["att_GNSS_mean"] for r in rows])
    out += _model1_rows(g, o, a, ga) if model1 else []
    out += _coverage_rows(data, axis, model1)
    if extra is not None:
        other = rel_rows(extra)
        big = lambda rs: max(max(r["pos_max"], r["att_max"]) for r in rs)  # noqa: E731
        this, that = big(rows), big(other)
        out.append(("The larger the AR1 variance, the larger the degradation (large vs small set).",
                    f"max AVLR/GMWM (position or orientation): {'small' if small else 'large'} set {pct(this)}, "
                    f"{extra.study['name']} {pct(that)}",
                    "agrees" if (this < that) == small else "differs"))
    return out


def _model1_rows(g, o, a, ga):
    return [
        ("The position degradation shows mostly during the outage (and, with a large AR1 variance, soon after "
         "GNSS returns).",
         f"mean AVLR/GMWM position over instances: GNSS {pct(g)}, outage {pct(o)}, after {pct(a)}",
         "agrees" if max(o, a) > g else "differs"),
        ("A wrong model hurts orientation more than position, also while GNSS is available.",
         f"mean AVLR/GMWM with GNSS: orientation {pct(ga)} vs position {pct(g)}", "agrees" if ga > g else "differs"),
    ]


def _coverage_rows(data, axis, model1: bool):
    gm = coverage_rows(data, "GMWM")
    av = coverage_rows(data, "AVLR")
    share = band_share(data, "GMWM")
    out = []
    out.append(("GMWM models have the correct coverage (about 70%) at all times.",
                f"GMWM coverage inside the Monte-Carlo band at {share:.0%} of (instance, epoch) pairs; mean coverage "
                f"error in the outage per {axis}: " + ", ".join(f"{p:.3g}: {pts(s['cov_outage'])}" for p, s in gm),
                "agrees" if share >= 0.9 else ("partly" if share >= 0.6 else "differs")))
    k = len(av) - 1 if model1 else min(range(len(av)), key=lambda j: av[j][1]["cov_outage"])
    out.append(("AVLR models are over-confident (negative coverage error) as tau_c grows." if model1 else
                "AVLR models largely under-estimate the uncertainty (over-confident, Fig. 11).",
                f"AVLR mean coverage error in the outage per {axis}: "
                + ", ".join(f"{p:.3g}: {pts(s['cov_outage'])}" for p, s in av),
                "agrees" if av[k][1]["cov_outage"] < -10 and av[k][1]["cov_outage"] < gm[k][1]["cov_outage"]
                else "differs"))
    return out
