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

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # runnable from a checkout without installing

from torchins.cli import main as torchins_main  # noqa: E402
from torchins.study.report import (  # noqa: E402
    FIGURES,
    coverage_estimates,
    fmt_estimates,
    load_study,
    paired_cells,
    ratio,
    ratio_estimates,
    spread,
    windows,
)
from torchins.study.uncertainty import Estimate  # noqa: E402

Estimate0 = Estimate(0.0, 0.0, 0.0)


def parse(argv, name: str):
    p = argparse.ArgumentParser(description=f"Reproduce the paper's study {name} (defaults: full size).")
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs per cell (config: 500)")
    p.add_argument("--instances", type=int, default=None, help="instances, spread over the sweep (config: all)")
    p.add_argument("--segment", type=float, nargs=2, metavar=("START", "DURATION"), default=None,
                   help="fly only this part of the flight (s); the outage [300, 360) s must lie inside")
    p.add_argument("--repeats", type=int, default=None, help="calibration draws per instance (config: 5)")
    p.add_argument("--workers", type=int, default=None, help="cells run in this many processes (default 1)")
    p.add_argument("--store", default=None, help=f"study folder (default experiments/{name}/study)")
    p.add_argument("--out", default=None, help=f"results folder (default experiments/{name})")
    return p.parse_args(argv)


def run_experiment(config: str, claims, argv=None, compare_with=None, name: str | None = None,
                   figures_hook=None) -> int:
    """Run `configs/<config>.yaml` at the requested size and write `experiments/<name>/results.md` (name:
    default the config's); `claims(data, extra)` returns rows (claim, the paper's number, measured, verdict);
    `compare_with` names other experiments (one name or a list) whose stores `extra` holds ({name: StudyData},
    those that have run), shown side by side; `figures_hook(data, out)` draws more figures into `out` and
    returns their file names."""
    name = name or config
    args = parse(argv, name)
    out = pathlib.Path(args.out or HERE / name)
    store = pathlib.Path(args.store or out / "study")
    cli = ["run", config, "--out", str(store)]
    if args.runs:
        cli += ["--runs", str(args.runs)]
    if args.instances:
        cli += ["--instances", str(args.instances)]
    if args.repeats:
        cli += ["--set", f"calibration.repeats={args.repeats}"]
    if args.workers:
        cli += ["--workers", str(args.workers)]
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
    extra = {}
    for other in ([compare_with] if isinstance(compare_with, str) else compare_with or []):
        folder = HERE / other / "study"
        if (folder / "study.json").is_file():
            extra[other] = load_study(folder)
    rows = claims(data, extra)
    if figures_hook is not None:
        figures = list(figures_hook(data, out)) + figures
    script = f"python experiments/{pathlib.Path(sys.argv[0]).name} " + " ".join(sys.argv[1:] if argv is None else argv)
    write_results(out, data, script.strip(), wall, rows, figures, store, extra)
    print(f"wrote {out / 'results.md'} ({wall:.0f} s)")
    return 0


def _torch_version() -> str:
    import torch

    return torch.__version__


def write_results(out, data, cli, wall, rows, figures, store, extra=None, notes=()):
    st = data.study
    traj = st["trajectory"]
    n_inst = len(st["instances"])
    k = st.get("repeats", 1)
    size = (f"N = {st['n_runs']} runs per cell, {len(data.instances)} of {n_inst} instance(s), {k} calibration "
            f"draw(s) per instance, filters {', '.join(data.filters)}, flight {traj['t0']:g}-{traj['t1']:g} s of "
            f"{traj['name']} at {traj['freq']:g} Hz, GNSS outage(s) {st['outages']} s")
    cal = st.get("calibration") or {}
    if cal.get("static"):
        size += f", calibration windows of {cal['n_samples'] / traj['freq']:g} s of {cal['static']}"
    elif cal:
        size += f", synthetic calibration recordings of {cal['n_samples'] / traj['freq']:g} s"
    full = st["n_runs"] >= 500 and len(data.instances) == n_inst and traj["t1"] - traj["t0"] >= 599 and k >= 5
    paper = "N = 500, 12 instances, one calibration" if data.is_sweep else "N = 500, one calibration"
    report = (store / "report.md").read_text()
    setup = [ln for ln in report.splitlines() if ln.startswith("Initial conditions:")]
    lines = [
        f"# {st['name']}: paper claims against measurements",
        "",
        f"Size: {size}." + ("" if full else f" **Reduced size** (the paper: {paper}; the configs: N = 500, all "
                                               "instances, the whole 600 s flight, 5 draws); rerun the script "
                                               "without options for the full size."),
        *([setup[0], ""] if setup else []),
        f"Command: `{cli}`. Wall time of the study: {sum(m['wall_s']['total'] for m in data.cells.values()):.0f} s "
        f"for its {len(data.cells)} cells (this invocation: {wall:.0f} s; a rerun reuses finished cells), on "
        f"{os.cpu_count()} CPU cores ({platform.machine()}, shared with other work), torch {_torch_version()}, "
        f"Python {platform.python_version()}. Study digest {st['digest']}.",
        "",
        "| paper's claim | the paper | measured here (95% Monte-Carlo intervals; spread over calibration draws) "
        "| verdict |",
        "|---|---|---|---|",
    ]
    lines += [f"| {c} | {p} | {m} | {v} |" for c, p, m, v in rows]
    lines += ["", VERDICTS, "", *notes]
    if "MLE" in data.filters and "GMWM" in data.filters:
        lines += mle_section(data)
    if extra:
        lines += ["## Side by side: conventions and AVLR rules", "", *side_by_side({st["name"]: data, **{
            e.study["name"]: e for e in extra.values()}}), ""]
    for f in figures:
        lines += [f"![{f}]({f})", ""]
    body = report.split("## Tables", 1)[-1] if "## Tables" in report else report.split("## Summary", 1)[-1]
    lines += ["## Tables of the study report", body.strip(), ""]
    (out / "results.md").write_text("\n".join(lines))


VERDICTS = (
    "How to read it. Ratios are mean errors (over runs and the 3 axes, then over the window's epochs) of AVLR "
    "divided by those of GMWM on the same noise realisations, in %. Windows: before = from 60 s after the start "
    "to the outage, outage = the 60 s without GNSS, after = the 60 s after it. Each ratio and coverage error has "
    "its 95% Monte-Carlo interval over the runs; with K calibration draws, the table gives the median over draws "
    "[lowest to highest] and n+/m-, the number of draws whose interval lies entirely above / below 100% (or 0). "
    "The paper reads its numbers off heat maps, so \"up to\" is compared with the largest epoch-wise ratio "
    "(median over draws) beside the window means. Verdicts, fixed before the runs: a claimed size \"up to +X%\" "
    "agrees when our largest ratio's excess is within a third of X of the paper's and the degradation is "
    "significant in every draw; \"similar\" agrees when every window-mean ratio's median lies in [90, 110]%; a "
    "sign claim agrees when it holds in every draw (significant), \"partly\" in some.")


def pct(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.0f}%"


def pts(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:+.1f} pts"


def epoch_max(data, a: str, b: str, key: str, i: int, mask, axis: int | None = None) -> list:
    """Per calibration draw: the largest epoch-wise ratio (%) of mean errors a / b of instance i over `mask`."""
    out = []
    for _, ca, cb in paired_cells(data, i, a, b):
        xa, xb = data.arrays(ca)[key], data.arrays(cb)[key]
        if axis is not None:
            xa, xb = xa[:, axis], xb[:, axis]
        out.append(100 * float(np.nanmax(ratio(xa, xb)[mask])))
    return out


def _med(values) -> float:
    return float(np.median(values)) if len(values) else math.nan


def _range(values) -> str:
    return f"{_med(values):.0f}% [{min(values):.0f} to {max(values):.0f}%]" if len(values) > 1 else pct(_med(values))


def size_verdict(paper: float, largest: float, es: list) -> str:
    """'up to +X%' claims (module's VERDICTS)."""
    sp = spread(es, 100.0) if es else None
    significant = sp is not None and sp["above"] == sp["k"]
    excess, ours = paper - 100, largest - 100
    if significant and abs(ours - excess) <= excess / 3:
        return "agrees"
    if significant:
        return f"AVLR worse, by {'more' if ours > excess else 'less'} than the paper ({ours:+.0f} vs {excess:+.0f} pts)"
    if sp is not None and sp["above"]:
        return f"partly: AVLR worse in {sp['above']} of {sp['k']} draws"
    return "differs: no significant degradation"


def similar_verdict(meds: list) -> str:
    worst = max(meds, key=lambda m: abs(m - 100))
    return "agrees" if all(90 <= m <= 110 for m in meds) else f"differs (up to {worst - 100:+.0f}%)"


def sign_verdict(es_lists: list, ref: float = 100.0, below: bool = False) -> str:
    """A sign claim over several estimate lists (above `ref`, or below it): agrees when each holds in every
    draw (its interval entirely on that side), partly when it does in some."""
    ok = partly = 0
    for es in es_lists:
        sp = spread(es, ref)
        hits = sp["below"] if below else sp["above"]
        ok += hits == sp["k"]
        partly += hits > 0
    return "agrees" if es_lists and ok == len(es_lists) else ("partly" if partly else "differs")


def window_table(data, a="AVLR", b="GMWM") -> tuple[dict, dict]:
    """{instance: row} of position and orientation ratio estimates a / b (see report.ratio_estimates)."""
    pos = {r["instance"]: r for r in ratio_estimates(data, a, b)}
    att = {r["instance"]: r for r in ratio_estimates(data, a, b, "win_orientation")}
    return pos, att


def sweep_claims(data, extra, peak: tuple, small: bool = False, model1: bool = True):
    """Rows of the model-1 (`model1`) and model-2 sweeps. peak: (claim, paper position %, paper orientation %)
    (None where the paper gives no number); `extra`: other studies by name."""
    w = windows(data)
    inst = data.instances
    pos, att = window_table(data)
    axis = data.study["axis"]
    ends = inst[-3:] if model1 else inst[:2] + inst[-2:]
    meds = [spread(r[win], 100)["median"] for t in (pos, att) for i in ends for win, r in [(x, t[i]) for x in w]
            if t[i].get(win)]
    at = ", ".join(f"{data.param(i):.3g}" for i in ends)
    desc = "; ".join(f"{axis} = {data.param(i):.3g}: pos. outage {fmt_estimates(pos[i].get('outage'), 100)}, "
                     f"att. outage {fmt_estimates(att[i].get('outage'), 100)}" for i in ends)
    claim = ("For long correlation times (WV ~ WN + RW) GMWM and AVLR perform similarly." if model1 else
             "AVLR matches GMWM only when both correlation times are small or both are large.")
    rows = [(claim, "similar (about 100%)", f"{axis} in {{{at}}}: every window-mean ratio's median in "
             f"[{min(meds):.0f}, {max(meds):.0f}]%; {desc}", similar_verdict(meds))]
    mid = inst[1:-1] if model1 else inst[2:-2]
    out_mask = w.get("outage", np.zeros(0, bool)) | w.get("after", np.zeros(0, bool))
    pk = {q: {i: epoch_max(data, "AVLR", "GMWM", key, i, out_mask) for i in mid}
          for q, key in (("pos", "position_mean"), ("att", "orientation_mean"))}
    text, verdicts = [], []
    for q, tbl, paper in (("position", pos, peak[1]), ("orientation", att, peak[2])):
        key = "pos" if q == "position" else "att"
        i = max(mid, key=lambda j: _med(pk[key][j]))
        text.append(f"{q}: largest epoch-wise ratio {_range(pk[key][i])} at {axis} = {data.param(i):.3g} "
                    f"(outage window mean {fmt_estimates(tbl[i].get('outage'), 100)})")
        if paper is not None:
            verdicts.append(f"{q}: {size_verdict(paper, _med(pk[key][i]), tbl[i].get('outage') or [])}")
        else:
            verdicts.append(f"{q}: {sign_verdict([tbl[i].get('outage') or []])} (AVLR worse)")
    paper_txt = (f"up to +{peak[1] - 100:.0f}% position, +{peak[2] - 100:.0f}% orientation" if peak[1] else
                 "AVLR worse (no number given)")
    rows.append((peak[0], paper_txt, "; ".join(text), "; ".join(verdicts)))
    if model1:
        rows += _model1_rows(data, pos, att, mid)
    rows += _coverage_rows(data, axis, model1)
    for name, other in (extra or {}).items():
        if {data.study["name"], name} == {"paper_model1_large", "paper_model1_small"}:  # the two sets, as run
            this, that = _largest(data), _largest(other)
            rows.append(("The larger the AR1 variance, the larger the degradation (large vs small set).",
                         "large set worse", f"largest epoch-wise ratio (position or orientation): "
                         f"{data.study['name']} {pct(this)}, {name} {pct(that)}",
                         "agrees" if (this < that) == small else "differs"))
    return rows


def _largest(data) -> float:
    w = windows(data)
    mask = np.ones_like(next(iter(w.values())), bool)
    return max(_med(epoch_max(data, "AVLR", "GMWM", k, i, mask)) for i in data.instances
               for k in ("position_mean", "orientation_mean"))


def _model1_rows(data, pos, att, mid):
    """The window claims, read at the three instances where AVLR degrades position most in the outage (where
    there is a degradation to locate; the others are near 100% in every window)."""
    def med(tbl, i, win):
        return spread(tbl[i][win], 100)["median"] if tbl[i].get(win) else math.nan

    top = sorted(mid, key=lambda i: -med(pos, i, "outage"))[:3]
    at = ", ".join(f"{data.param(i):.3g}" for i in top)
    b, o, a = (_med([med(pos, i, k) for i in top]) for k in ("before", "outage", "after"))
    ab = _med([med(att, i, "before") for i in top])
    return [
        ("The position degradation shows mostly during the outage (and, with a large AR1 variance, soon after "
         "GNSS returns).", "outage > before",
         f"median over the 3 most degraded instances ({data.study['axis']} = {at}) of the window-mean position "
         f"ratio: before {pct(b)}, outage {pct(o)}, after {pct(a)}", "agrees" if max(o, a) > b else "differs"),
        ("A wrong model hurts orientation more than position, also while GNSS is available.",
         "orientation > position", f"the same instances, before the outage: orientation {pct(ab)} vs position "
         f"{pct(b)}", "agrees" if ab > b else "differs"),
    ]


def _coverage_rows(data, axis, model1: bool):
    band = 196 * math.sqrt(0.21 / data.study["n_runs"])
    gm = {r["instance"]: r for r in coverage_estimates(data, "GMWM")}
    av = {r["instance"]: r for r in coverage_estimates(data, "AVLR")}
    gmed = [spread(r[w], 0)["median"] for r in gm.values() for w in windows(data) if r.get(w)]
    worst = max(gmed, key=abs)
    out = [("GMWM models have the correct coverage (about 70%) at all times.", "coverage error about 0",
            f"GMWM window-mean coverage errors (median over draws) within [{min(gmed):+.1f}, {max(gmed):+.1f}] pts "
            f"over all instances and windows; the Monte-Carlo band of one epoch is +-{band:.1f} pts; in the outage "
            f"per {axis}: " + ", ".join(f"{data.param(i):.3g}: {fmt_estimates(r.get('outage'), 0, '+.1f')}"
                                        for i, r in gm.items()),
            "agrees" if abs(worst) <= band else f"differs (worst {worst:+.1f} pts)")]
    inst = list(av)
    tail = inst[-1:] if model1 else inst
    av_txt = ", ".join(f"{data.param(i):.3g}: {fmt_estimates(av[i].get('outage'), 0, '+.1f')}" for i in inst)
    if not model1:  # the paper's Fig. 11: the instance where AVLR is most over-confident
        tail = [min(tail, key=lambda i: spread(av[i].get("outage") or [Estimate0], 0)["median"])]
    verdict = sign_verdict([av[i].get("outage") or [] for i in tail], ref=0.0, below=True)
    out.append(("AVLR models are over-confident (negative coverage error) as tau_c grows." if model1 else
                "AVLR models largely under-estimate the uncertainty (over-confident, Fig. 11).",
                "negative coverage error", f"AVLR coverage error in the outage per {axis}: {av_txt}", verdict))
    return out


def side_by_side(studies: dict) -> list[str]:
    """Markdown lines: for each study and each compared pair, the outage and before window-mean ratios per
    instance (median over draws), so that conventions and AVLR rules can be compared."""
    cols, rows = [], {}
    for name, d in studies.items():
        for a, b in d.pairs:
            if b != "GMWM" or a == "true model":
                continue
            pos, att = window_table(d, a, b)
            cols.append(f"{name}: {a}/{b} pos. / att. outage (before)")
            for i in d.instances:
                def m(t, w, i=i):
                    es = t[i].get(w)
                    return pct(spread(es, 100)["median"]) if es else "-"
                rows.setdefault(_fmt_param(d, i), {})[cols[-1]] = (f"{m(pos, 'outage')} / {m(att, 'outage')} "
                                                                    f"({m(pos, 'before')} / {m(att, 'before')})")
    first = next(iter(studies.values()))
    label = f"{first.study['axis']} [{first.study.get('unit', '')}]" if first.is_sweep else "instance"
    out = [f"| {label} | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for p, r in rows.items():
        out.append(f"| {p} | " + " | ".join(r.get(c, "-") for c in cols) + " |")
    return ["Window-mean error ratios against GMWM in % (median over calibration draws): position / orientation "
            "in the outage (before the outage in brackets).", "", *out]


MLE_SIMULATION = HERE / "mle_simulation" / "results.md"


def mle_section(data) -> list[str]:
    """Markdown lines on the third calibration method, maximum likelihood (`torchins.calibration.fit_mle`, the
    structures of the study's gmwm section): its window-mean error ratios against GMWM and both coverage
    errors per instance, a summary, and the simulation table of the estimator itself."""
    w = [k for k in ("before", "outage", "after") if k in windows(data)]
    pos, att = window_table(data, "MLE", "GMWM")
    gm = {r["instance"]: r for r in coverage_estimates(data, "GMWM")}
    ml = {r["instance"]: r for r in coverage_estimates(data, "MLE")}
    label = f"{data.study['axis']} [{data.study.get('unit', '')}]" if data.is_sweep else "instance"
    head = " | ".join([f"pos. {k}" for k in w] + [f"att. {k}" for k in w])
    out = ["## Third method: maximum likelihood", "",
           "MLE fits the same structures as GMWM (the study's gmwm section) to the same calibration recordings "
           "by maximising the exact Gaussian likelihood of the static series (Kalman-filter likelihood, "
           "`torchins.calibration.fit_mle`, started from the GMWM fit and from a multi-start of Whittle fits). "
           "Mean error of MLE relative to GMWM in % on the same noise realisations (100 = equal, above = MLE "
           "worse), with the coverage error of each in the outage (points; negative = over-confident):", "",
           f"| {label} | {head} | GMWM coverage err. outage | MLE coverage err. outage |",
           "|---|" + "---|" * (2 * len(w) + 2)]
    meds, sig, n_est = [], 0, 0
    for i in data.instances:
        cells = [fmt_estimates(t[i].get(k), 100, ".1f") for t in (pos, att) for k in w]
        for t in (pos, att):
            for k in w:
                if t[i].get(k):
                    sp = spread(t[i][k], 100)
                    meds.append(sp["median"])
                    sig += sp["above"] + sp["below"]
                    n_est += sp["k"]
        out.append(f"| {_fmt_param(data, i)} | " + " | ".join(cells) + f" | "
                   f"{fmt_estimates(gm[i].get('outage'), 0, '+.1f')} | {fmt_estimates(ml[i].get('outage'), 0, '+.1f')} |")
    if meds:
        worst = max(meds, key=lambda m: abs(m - 100))
        out += ["", f"Over all instances and windows the median MLE/GMWM ratio lies in [{min(meds):.1f}, "
                    f"{max(meds):.1f}]% (furthest from 100: {worst:.1f}%); {sig} of {n_est} per-draw intervals "
                    "exclude 100%. The paper has no likelihood column; its claims concern GMWM against AVLR."]
    cal = {f: [m["wall_s"]["calibration"] for m in data.cells.values() if m.get("filter") == f and "wall_s" in m]
           for f in ("GMWM", "MLE")}
    if all(cal.values()):
        n = (data.study.get("calibration") or {}).get("n_samples")
        of = f" of {n:,} samples per channel" if n else ""
        out += ["", f"Calibration time per recording{of} (all channels; median over the study's cells, on a "
                    f"machine shared with the study's other cells): GMWM {_med(cal['GMWM']):.1f} s, MLE "
                    f"{_med(cal['MLE']):.1f} s."]
    if MLE_SIMULATION.is_file():
        sim = MLE_SIMULATION.read_text().split("\n", 1)[1].strip()
        out += ["", "### The estimator on simulated series", "",
                "From [experiments/mle_simulation/results.md](../mle_simulation/results.md) "
                "(`python experiments/mle_simulation.py`):", "", sim.replace("\n### ", "\n#### ")]
    return out + [""]


def _fmt_param(d, i) -> str:
    if not d.is_sweep:
        return "-"
    p = d.param(i)
    return p if isinstance(p, str) else f"{p:.3g}"


def single_claims(data, extra=None):
    """Rows of the real-sensor comparison (paper VI-B, Fig. 13): up to +15% position, +45% orientation, yaw +50%."""
    i = data.instances[0]
    w = windows(data)
    every = np.ones_like(next(iter(w.values())), bool)
    pos, att = window_table(data)
    yaw = {r["instance"]: r for r in ratio_estimates(data, "AVLR", "GMWM", "win_orientation_axis:2")}[i]
    rows = []
    for q, tbl, key, paper, ax in (("position", pos, "position_mean", 115, None),
                                   ("orientation", att, "orientation_mean", 145, None),
                                   ("yaw (body z axis)", {i: yaw}, "orientation_axis", 150, 2)):
        peak = epoch_max(data, "AVLR", "GMWM", key, i, every, axis=ax)
        wins = "; ".join(f"{k} {fmt_estimates(tbl[i].get(k), 100)}" for k in w if tbl[i].get(k))
        es = max((tbl[i].get(k) or [] for k in w), key=lambda es: spread(es, 100)["median"] if es else -1)
        rows.append((f"AVLR models are worse than GMWM ones in {q}.", f"up to +{paper - 100}%",
                     f"largest epoch-wise ratio {_range(peak)}; window means: {wins}",
                     size_verdict(paper, _med(peak), es)))
    gm = coverage_estimates(data, "GMWM")[0]
    av = coverage_estimates(data, "AVLR")[0]
    g, a = (spread(x.get("outage") or [Estimate0], 0)["median"] for x in (gm, av))
    rows.append(("GMWM's uncertainty is more trustworthy than AVLR's (coverage, Sec. VI-A).",
                 "smaller coverage error",
                 f"coverage error in the outage: GMWM {fmt_estimates(gm.get('outage'), 0, '+.1f')}, AVLR "
                 f"{fmt_estimates(av.get('outage'), 0, '+.1f')} pts", "agrees" if abs(g) < abs(a) else "differs"))
    return rows
