"""`calibrate_command`: static recording -> per-channel models (YAML and JSON) and figures, for the CLI."""
from __future__ import annotations

__all__ = ["calibrate_command", "load_recording"]

import json
import pathlib

import numpy as np

from ..errors import bad_input
from ..files import write_figure, write_text
from ..paths import component_problem
from ..processes import SensorModel
from ..progress import Progress
from ..recordings import read_recording
from .avlr import avlr_auto
from .diagnostics import bound_tau_c, fit_warnings, ieee952_summary, summary_table
from .gmwm import gmwm
from .variance import allan_variance, wavelet_variance

_WHERE = "calibrate"
_UNITS = {"gyro": "rad/s", "accel": "m/s^2"}
# relative cost of the steps of one channel, for the ETA
_COST = {"wv": 0.6, "gmwm": 1.0, "avlr": 0.1, "figures": 1.0}


def load_recording(data, freq=None, **options) -> tuple[dict, float]:
    """Read a static recording: ``({sensor: (samples (k, N) float64, channel names)}, freq)``.

    `data`: a file (.csv, .npz, .npy, .mat) or a data-set name; `options` (columns, units, time_column,
    time_unit) and the formats, units and checks are those of `torchins.recordings.read_recording`. The
    samples are in SI units (gyro rad/s, accel m/s^2). An explicit `freq` (Hz) overrides the file's.
    """
    rec = read_recording(data, freq, where=_WHERE, **options)
    return {s: (np.ascontiguousarray(a.T), rec.channel_names(s)) for s, a in rec.sensors.items()}, rec.freq


def _select(sensors: dict, channels) -> dict:
    """Keep the requested sensors ("gyro") or channels ("gyro x"); None keeps all."""
    if channels is None:
        return sensors
    wanted = [channels] if isinstance(channels, str) else list(channels)
    known = [n for _, names in sensors.values() for n in names]
    out = {}
    for w in wanted:
        if w in sensors:
            out[w] = sensors[w]
            continue
        hit = [(s, i) for s, (_, names) in sensors.items() for i, n in enumerate(names) if n == w]
        if not hit:
            raise bad_input(_WHERE, "channels", w, f"a sensor ({', '.join(sensors)}) or channel ({', '.join(known)})")
        s, i = hit[0]
        x, names = out.get(s, (np.empty((0, sensors[s][0].shape[1])), []))
        out[s] = (np.concatenate([x, sensors[s][0][i:i + 1]]), names + [sensors[s][1][i]])
    return out


def _models_dict(models: list) -> dict:
    """A 3-axis sensor as a `SensorModel` dict (readable by SensorModel.from_dict), else one Sum per channel."""
    if len(models) == 3:
        return SensorModel(models).to_dict()
    return {"channels": [m.to_dict() for m in models]}


def calibrate_command(data: str | pathlib.Path, freq: float | None = None, model: str = "WN + 2*AR1",
                      method: str = "both", out: str | pathlib.Path = "calibration", channels: object = None,
                      seed: int = 0, robust: bool = False, max_tau_c: float | str | None = "recording",
                      columns: object = None, units: object = None, time_column: object = None,
                      time_unit: str | None = None, progress: bool = False) -> str:
    """Calibrate every channel of a static recording and write models, checks and figures to `out`.

    Args:
        data: a recording file (.csv, .npz, .npy, .mat) or a data-set name (see `load_recording`).
        freq: sampling rate in Hz when the file does not give it (or to override it).
        model: GMWM model for each channel, e.g. "WN + 2*AR1".
        method: "gmwm", "avlr" (automatic WN + RW regions, `avlr_auto`) or "both" (the default, as in the CLI).
        out: output folder: ``models.yaml``, ``models.json``, ``summary.md`` (IEEE-952 figures per channel)
            and one ``<sensor>_wv.png`` (and, with AVLR, ``<sensor>_av.png``) per sensor.
        channels: sensors ("gyro") or channels ("gyro x") to calibrate; all by default.
        seed: seed of the GMWM random starts. robust: robust wavelet variance.
        max_tau_c: bound on fitted AR1 correlation times: "recording" (the default: the recording's length,
            beyond which it cannot tell them from a random walk), a time in s, or None (the fits as they are).
        columns, units, time_column, time_unit: how to read the file (`torchins.recordings.read_recording`).
        progress: show progress with an ETA on stderr (`torchins.progress`).
    Returns:
        A short text summary: one line per channel and method, the warnings of `diagnostics.fit_warnings`,
        the IEEE-952 table and the files written.
    """
    if method not in ("gmwm", "avlr", "both"):
        raise bad_input(_WHERE, "method", method, "'gmwm', 'avlr' or 'both'")
    if not (max_tau_c is None or max_tau_c == "recording" or (isinstance(max_tau_c, (int, float)) and
                                                            not isinstance(max_tau_c, bool) and max_tau_c > 0)):
        raise bad_input(_WHERE, "max_tau_c", max_tau_c, "'recording', a time in s > 0, or None")
    sensors, f = load_recording(data, freq, columns=columns, units=units, time_column=time_column,
                                time_unit=time_unit)
    sensors = _select(sensors, channels)
    for sensor in sensors:  # each names its figures <sensor>_wv.png: never a path out of the output folder
        if component_problem(sensor):
            raise bad_input(_WHERE, f"{pathlib.Path(data).name}: array name", sensor, component_problem(sensor))
    outdir = pathlib.Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    n = next(iter(sensors.values()))[0].shape[1]
    duration = n / f
    cap = duration if max_tau_c == "recording" else max_tau_c
    methods = [m for m in ("gmwm", "avlr") if method in (m, "both")]
    report = {"source": str(data), "freq": f, "method": method, "duration_s": duration,
              "max_tau_c": cap, "sensors": {}}
    lines, tables = [], []
    bar = Progress(_WHERE, sum(len(names) * (sum(_COST[m] for m in methods) + _COST["wv"] + _COST["figures"])
                               for _, names in sensors.values()), enabled=progress)
    done = 0.0
    for sensor, (x, names) in sensors.items():
        k = len(names)
        with bar.running(f"{sensor}: wavelet variance", done):
            wv = wavelet_variance(x, f, robust=robust)
            av = allan_variance(x, f) if "avlr" in methods else None
        done += k * _COST["wv"]
        entry = {"unit": _UNITS.get(sensor), "channels": names, "n": int(x.shape[1])}
        fitted, rows = {}, []
        for m in methods:
            with bar.running(f"{sensor}: {m.upper()} of {k} channel{'s' if k > 1 else ''}", done):
                fitted[m], entry[m] = _fit(m, sensor, x, wv, av, names, model, seed, cap, duration)
            done += k * _COST[m]
            for name, model_, warns in zip(names, fitted[m]["models"], fitted[m]["warnings"]):
                lines.append(f"{name}: {m.upper()} {model_!r}" + (f" (objective {fitted[m]['objective'][names.index(name)]:.4g})"
                                                                  if m == "gmwm" else ""))
                lines += [f"  warning: {w.message}" for w in warns]
                rows.append((name, m.upper(), entry[m]["ieee952"][name]))
        report["sensors"][sensor] = entry
        tables.append(f"### {sensor}\n\n" + summary_table(rows))
        with bar.running(f"{sensor}: figures", done):
            _figures(outdir, sensor, wv, av, fitted, names, _UNITS.get(sensor))
        done += k * _COST["figures"]
    write_text(outdir / "models.json", json.dumps(report, indent=2))
    import yaml

    write_text(outdir / "models.yaml", yaml.safe_dump(report, sort_keys=False))
    heading = (f"# IEEE-952 figures of {data} ({n} samples at {f:g} Hz, {duration:g} s)\n\nFrom each fitted model: "
               "random walks from its white noise and random-walk terms, bias instability = min of its Allan "
               "deviation / 0.664 over the recording's cluster times; Gauss-Markov terms as correlation time and "
               "stationary sd (in the unit of the bias instability).\n\n")
    write_text(outdir / "summary.md", heading + "\n\n".join(tables) + "\n")
    bar.close(f"{sum(len(v[1]) for v in sensors.values())} channels")
    figures = ", ".join(f"{s}_{kind}.png" for s in sensors for kind in (["wv", "av"] if "avlr" in methods else ["wv"]))
    n_warn = sum(1 for ln in lines if ln.startswith("  warning:"))
    lines += ["", *tables, ""]
    if n_warn:
        lines.append(f"{n_warn} warning{'s' if n_warn > 1 else ''}: also in models.yaml and on the figures")
    lines.append(f"wrote {outdir}/: models.yaml, models.json, summary.md, {figures}")
    return "\n".join(lines)


def _fit(method, sensor, x, wv, av, names, model, seed, cap, duration) -> tuple[dict, dict]:
    """One method on one sensor -> (fitted {models, warnings, objective}, its YAML entry)."""
    f = float(wv.freq)
    if method == "gmwm":
        fit = fits = gmwm(wv, model, seed=seed)
        models, objective = list(fit.models), fit.objective.reshape(-1).tolist()
        entry = {"requested": model, "objective": objective}
    else:
        fits = [avlr_auto(av[i]) for i in range(len(names))]
        models, objective = [a.model for a in fits], None
        entry = {"coefficients": [a.coefficients for a in fits], "regions": [a.regions for a in fits],
                 "notes": [list(a.notes) for a in fits]}
    bounded = [[] for _ in names]
    if cap is not None:
        for i, m in enumerate(models):
            models[i], bounded[i] = bound_tau_c(m, cap, f)
    warns = [fit_warnings(m, wv, i, duration, cap) for i, m in enumerate(models)]
    taus = av.taus.numpy() if av is not None else wv.scales.numpy() / 2
    entry = {"model": _models_dict(models), "strings": [m.to_string() for m in models], **entry,
             "bounded": {n: b for n, b in zip(names, bounded) if b},
             "warnings": {n: [w.message for w in ws] for n, ws in zip(names, warns) if ws},
             "ieee952": {n: ieee952_summary(m, sensor, f, taus) for n, m in zip(names, models)}}
    return {"models": models, "warnings": warns, "objective": objective, "results": fits}, entry


def _figures(outdir, sensor, wv, av, fitted, names, unit):
    from matplotlib.figure import Figure

    from .plot import plot_av, plot_wv

    k = len(names)
    main = "gmwm" if "gmwm" in fitted else "avlr"
    fig = Figure(figsize=(5.0 * k, 4.6), layout="constrained")
    for i, ax in enumerate(fig.subplots(1, k, squeeze=False)[0]):
        others = {"AVLR": fitted["avlr"]["models"][i]} if main == "gmwm" and "avlr" in fitted else None
        warns = {m.upper(): fitted[m]["warnings"][i] for m in fitted}
        plot_wv(wv, fitted[main]["models"][i], series=i, ax=ax, unit=unit, title=names[i], others=others,
                warnings=warns, model_label=f"{main.upper()} model WV")
    write_figure(outdir / f"{sensor}_wv.png", fig, dpi=110)
    if "avlr" in fitted:
        fig = Figure(figsize=(5.0 * k, 4.2), layout="constrained")
        for i, ax in enumerate(fig.subplots(1, k, squeeze=False)[0]):
            plot_av(av, fitted["avlr"]["results"][i], series=i, ax=ax, unit=unit, title=names[i])
        write_figure(outdir / f"{sensor}_av.png", fig, dpi=110)
