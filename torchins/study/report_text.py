"""Study report, its text and tables: the headline, the conclusion, the navigation-error table, the set-up
paragraphs, and `Doc`, the blocks of the report rendered as Markdown or as one HTML page."""
from __future__ import annotations

__all__ = ["Doc", "ERROR_COLUMNS", "conclusion", "headline", "short_model", "summary_rows"]

import base64
import html
import pathlib
import re

from .. import navigation_errors
from .report_data import (
    StudyData,
    _f,
    _instance_label,
    cell_stats,
    coverage_estimates,
    error_estimates,
    fmt_estimates,
    ratio_estimates,
    spread,
    windows,
)
from .uncertainty import WINDOWS as WINDOW_ORDER


def _interval_note(data: StudyData) -> str:
    k = max((len(data.draws(i, f)) for i in data.instances for f in data.filters), default=1)
    base = ("Window means with their 95% Monte-Carlo intervals (delta method over the runs; ratios paired on the "
            "same noise realisations)")
    if k <= 1:
        return base + ": value (low to high)."
    return (base + f"; {k} calibration draws per instance: median [lowest to highest draw] and n+/m-: the number "
            "of draws whose interval lies entirely above / below 100% (coverage: above / below 0), so a conclusion "
            "that holds in every draw reads k+/0- or 0+/k-.")


def _conventions_text(st: dict) -> str:
    c = st.get("conventions")
    if not c:
        return ""
    ini = c.get("initial") or {}
    from ..conventions import describe_sensor_rule

    return (f"Initial conditions: {c.get('preset')} conventions (truth Gauss-Markov states start "
            f"{'at zero' if c.get('truth') == 'zero' else 'in their stationary law'}; filter sensor variances "
            f"{describe_sensor_rule(c.get('sensors'))}; initial navigation sigmas {ini.get('position', 0):g} m, "
            f"{ini.get('velocity', 0):g} m/s, {ini.get('attitude', 0):g} rad).")


# calibrators registered with torchins, by the name their cells record
_BUILTIN_CALIBRATORS = {"mle": "maximum likelihood"}


def _calibration_text(st: dict, cells: dict) -> str:
    """The calibrated filters and their methods; a calibrator of the plug-in protocol is named as its cells
    recorded it (`cells`: cell -> metadata)."""
    cal = st.get("calibration") or {}
    parts = []
    for name, v in (cal.get("variants") or {}).items():
        if v.get("method") == "avlr":
            parts.append(f"{name}: AVLR, {v.get('rule')} white-noise rule"
                         + (", with a turn-on bias term" if v.get("turn_on_bias") else ""))
        elif v.get("method") == "plugin":
            used = next(((m.get("calibration") or {}).get("method") for m in cells.values()
                         if m.get("filter") == name), None)
            label = _BUILTIN_CALIBRATORS.get(used, f"calibrator {used or 'plug-in'}")
            parts.append(f"{name}: {label}" + ("" if used else " (no finished cell)"))
        else:
            parts.append(f"{name}: {str(v.get('method')).upper()}")
    k = st.get("repeats", 1)
    return (("Calibrated filters: " + "; ".join(parts) + ". ") if parts else "") + (
        f"{k} independent calibration recordings per instance (draws)." if k > 1 else "")


def _verdict(es: list, a: str, b: str) -> str:
    sp = spread(es, 100.0)
    if sp["above"] == sp["k"]:
        return f"{a} worse" + (" in every draw" if sp["k"] > 1 else "")
    if sp["below"] == sp["k"]:
        return f"{a} better" + (" in every draw" if sp["k"] > 1 else "")
    return "no significant difference" if sp["above"] == sp["below"] == 0 else "depends on the draw"


def _pct_text(es: list) -> str:
    if len(es) == 1:
        return f"{es[0].value:.0f}% (95% interval {es[0].low:.0f} to {es[0].high:.0f}%)"
    sp = spread(es, 100.0)
    return (f"{sp['median']:.0f}% (median of {sp['k']} calibration draws, {sp['lo']:.0f} to {sp['hi']:.0f}%; "
            f"interval above 100% in {sp['above']}, below in {sp['below']})")


def headline(data: StudyData) -> list[str]:
    """One-line conclusions: per compared pair, the position and orientation error ratios in the outage (or
    the first window) with their intervals, over the instances of a sweep at its worst instance."""
    wins = list(windows(data))
    if not wins:
        return []
    w = "outage" if "outage" in wins else wins[0]
    lines = []
    for a, b in data.pairs:
        parts = []
        for q, key in (("position error (mean abs. over runs and N, E, D)", "win_position"),
                       ("orientation error (mean abs. over runs and body axes)", "win_orientation")):
            rows = [r for r in ratio_estimates(data, a, b, key) if r.get(w)]
            if not rows:
                continue
            r = max(rows, key=lambda r: spread(r[w], 100.0)["median"])
            at = f" (worst at {data.study['axis']} = {_f(r['param'])})" if data.is_sweep and len(rows) > 1 else ""
            parts.append(f"{q} {_pct_text(r[w])}{at}: {_verdict(r[w], a, b)}")
        if parts:
            lines.append(f"{a} / {b}: " + "; ".join(parts) + f" ({w} window).")
    return lines


def _conclusion_tables(doc: "Doc", data: StudyData):
    """Interval tables of every compared pair and every filter's coverage error, by window."""
    st = data.study
    label = _axis_label(st) if data.is_sweep else "instance"
    wins = [w for w in ("before", "outage", "after") if w in windows(data)]
    for a, b in data.pairs:
        pos, att = ratio_estimates(data, a, b), ratio_estimates(data, a, b, "win_orientation")
        header = [label] + [f"mean abs. pos. err. ratio, {w} [%]" for w in wins] + [
            f"mean abs. att. err. ratio, {w} [%]" for w in wins]
        body = [[_f(rp["param"])] + [fmt_estimates(rp.get(w), 100) for w in wins]
                + [fmt_estimates(ra.get(w), 100) for w in wins] for rp, ra in zip(pos, att)]
        doc.p(f"Mean error of {a} relative to {b} in % (100 = equal, above = {a} worse; position and orientation "
              "errors are mean absolute errors over the runs and the 3 axes, averaged over the window):")
        doc.table(header, body)
    header = [label, "filter"] + [f"coverage err. {w} [pts]" for w in wins] + [
        f"mean abs. pos. err. (N, E, D avg.) {w} [m]" for w in wins]
    body = []
    for f in data.filters:
        cov, err = coverage_estimates(data, f), error_estimates(data, f)
        for rc, re_ in zip(cov, err):
            if any(w in rc for w in wins):
                # by the parameter's value; named instances (strings) in instance order
                key = rc["instance"] if data.is_categorical or not data.is_sweep else rc["param"]
                body.append((key, [_f(rc["param"]), f] + [fmt_estimates(rc.get(w), 0, "+.1f") for w in wins]
                             + [fmt_estimates(re_.get(w), None, ".3g") for w in wins]))
    body = [r for _, r in sorted(body, key=lambda kr: kr[0])]  # stable: filters keep their order
    doc.p(f"Coverage error of the {st['level']:.0%} ellipsoid (window-mean coverage minus {st['level']:.0%}; "
          "negative = over-confident) and mean absolute position error (over runs, the N, E, D axes and the "
          "window) per filter:")
    doc.table(header, body)
    doc.p(_interval_note(data))


# ------------------------------------------------------------------------------------------------ navigation errors
def summary_rows(data: StudyData) -> list[dict]:
    """Tidy rows (`torchins.navigation_errors.COLUMNS`) of every finished cell with error arrays: one per
    filter, instance, draw, window, quantity and statistic (angles in deg)."""
    order = {f: k for k, f in enumerate(data.filters)}
    rows = []
    for c, m in sorted(data.cells.items(), key=lambda kv: (kv[1]["instance"], order.get(kv[1]["filter"], 0),
                                                           kv[1].get("draw") or 0)):
        e = data.error_arrays(c)
        if e is not None:
            rows += navigation_errors.rows_from_study_arrays(e, data.error_windows(c), filter=m["filter"],
                                                             instance=m["instance"], draw=m.get("draw"))
    return rows


ERROR_COLUMNS = (("pos_horizontal", "rms", "horizontal RMS [m]"), ("pos_horizontal", "cep50", "CEP50 [m]"),
                 ("pos_horizontal", "cep95", "CEP95 [m]"), ("pos_vertical", "rms", "vertical RMS [m]"),
                 ("pos_vertical", "p95", "vertical 95% [m]"), ("vel_horizontal", "rms", "horiz. velocity RMS [m/s]"),
                 ("att_roll", "rms", "roll RMS [deg]"), ("att_pitch", "rms", "pitch RMS [deg]"),
                 ("att_yaw", "rms", "yaw RMS [deg]"), ("att_3d", "rms", "attitude angle RMS [deg]"))


def _headline_window(data: StudyData) -> str | None:
    wins = list(windows(data))
    return None if not wins else ("outage" if "outage" in wins else wins[0])


def _error_table(doc: Doc, data: StudyData, rows: list[dict]):
    """The errors engineers read, first calibration draw: per filter (and instance) and window (the headline
    window only in a sweep), with 95% Monte-Carlo intervals."""
    first = [r for r in rows if (r["draw"] or 0) == 0]
    if not first:
        return
    wins = [w for w in WINDOW_ORDER if any(r["window"] == w for r in first)]
    if data.is_sweep:
        wins = [w for w in wins if w == _headline_window(data)] or wins[:1]
    index = {(r["instance"], r["filter"], r["window"], r["quantity"], r["statistic"]): r for r in first}
    cols = [c for c in ERROR_COLUMNS if any(k[3:] == c[:2] for k in index)]
    label = [_axis_label(data.study)] if data.is_sweep else []
    header = label + ["filter", "window"] + [c[2] for c in cols]
    body = []
    for i in data.instances:
        for f in data.filters:
            for w in wins:
                got = [index.get((i, f, w, q, s)) for q, s, _ in cols]
                if any(got):
                    body.append(([_f(data.param(i))] if data.is_sweep else []) + [f, w] + [
                        "-" if r is None else f"{r['value']:.3g} ({r['lo']:.3g} to {r['hi']:.3g})" for r in got])
    doc.p("Navigation errors (estimate minus truth; positions in NED): RMS over the runs and the window's epochs; "
          "CEP50 / CEP95 and the vertical 95% are percentiles over the runs of each run's RMS over the window; "
          "roll, pitch, yaw: ZYX Euler angles of the estimated attitude minus the reference's; attitude angle: "
          "|Log(R_hat^T R)|. 95% Monte-Carlo intervals in brackets (delta method for RMS, order statistics for "
          "percentiles; 'inf': too few runs to bound a percentile). summary.csv holds every window, draw, "
          "quantity (N, E, D, velocity, body axes) and statistic (mean, RMS, p50, p95).")
    doc.table(header, body)


def conclusion(data: StudyData, rows: list[dict]) -> str | None:
    """The report's one-line conclusion: the compared pairs' error ratios (`headline`), else each filter's
    horizontal RMS error and CEP95 in the headline window, else its mean position error there."""
    lines = headline(data)
    if lines:
        return " ".join(lines)
    w = _headline_window(data)
    if w is None:
        return None
    i = data.instances[0]
    parts = []
    for f in data.filters:
        got = {r["statistic"]: r for r in rows if (r["instance"], r["filter"], r["window"], r["quantity"]) ==
               (i, f, w, "pos_horizontal") and (r["draw"] or 0) == 0}
        if "rms" in got:
            rms, cep = got["rms"], got["cep95"]
            parts.append(f"{f}: horizontal RMS error {rms['value']:.3g} m ({rms['lo']:.3g} to {rms['hi']:.3g}), "
                         f"CEP95 {cep['value']:.3g} m")
        elif data.cell(i, f):
            parts.append(f"{f}: mean |position error| over N, E, D "
                         f"{_f(cell_stats(data, data.cell(i, f)).get(f'pos_{w}'))} m")
    where = f" of {_instance_label(data, i)}" if len(data.instances) > 1 else ""
    return "; ".join(parts) + f" ({w} window{where}, 95% Monte-Carlo intervals)." if parts else None


# ------------------------------------------------------------------------------------------------ document
class Doc:
    """Blocks of a report, rendered as Markdown or as one HTML page with embedded figures."""

    def __init__(self):
        self.blocks = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def table(self, header: list, rows: list):
        self.blocks.append(("table", header, rows))

    def fig(self, path: pathlib.Path, caption: str):
        self.blocks.append(("fig", path, caption))

    def markdown(self, root: pathlib.Path) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |\n|" + "---|" * len(b[1]))
                out[-1] += "".join("\n| " + " | ".join(str(c) for c in r) + " |" for r in b[2])
            else:
                out.append(f"![{b[2]}]({b[1].relative_to(root).as_posix()})\n\n*{b[2]}*")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        body = []
        for b in self.blocks:
            if b[0] == "h":
                body.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                body.append(f"<p>{html.escape(b[1])}</p>")
            elif b[0] == "table":
                head = "".join(f"<th>{html.escape(str(c))}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            else:
                data = base64.b64encode(pathlib.Path(b[1]).read_bytes()).decode()
                body.append(f'<figure><img alt="{html.escape(b[2])}" src="data:image/png;base64,{data}">'
                            f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
                 "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}td,th{border:1px solid #bbb;"
                 "padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}"
                 "figcaption{font-size:0.9em;color:#555}")
        return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _axis_label(st: dict) -> str:
    return f"{st['axis']} [{st['unit']}]" if st.get("unit") else st["axis"]


def short_model(text: str) -> str:
    """A model string with its parameter values to 4 significant digits (the store keeps them exact)."""
    def fmt(m):
        v = float(m.group(2))
        if m.group(1) == "phi" and v > 0.999:
            return f"phi=1-{1 - v:.3g}"  # keeps correlation times apart that 4 digits of phi would merge
        return f"{m.group(1)}={v:.4g}"

    return re.sub(r"(\w+)=([-+]?\d[\d.]*(?:e[-+]?\d+)?)", fmt, text)


def _axis_model(text: str) -> str:
    return short_model(text.split(";")[0].strip())
