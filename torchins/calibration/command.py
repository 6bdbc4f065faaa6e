"""`calibrate_command`: static recording -> per-channel models (YAML and JSON) and figures, for the CLI."""
from __future__ import annotations

import json
import pathlib

import numpy as np

from ..errors import TorchinsError, bad_input
from ..files import read_npy, read_npz, write_figure, write_text
from ..paths import component_problem
from ..processes import SensorModel
from .avlr import avlr_auto
from .gmwm import gmwm
from .variance import allan_variance, wavelet_variance

_WHERE = "calibrate"
_UNITS = {"gyro": "rad/s", "accel": "m/s^2"}
_AXES = ("x", "y", "z")
_NO_RATE = {".npy": "an .npy file holds samples only (an .npz can store the rate as a scalar array freq)",
            ".npz": "the file has no scalar array freq", ".csv": "the file has no t or time column (s)"}


def _channel_names(sensor: str, k: int) -> list[str]:
    return [f"{sensor} {_AXES[i]}" if k == 3 else f"{sensor} {i}" for i in range(k)] if k > 1 else [sensor]


def load_recording(data, freq=None) -> tuple[dict, float]:
    """Read a static recording: ``({sensor: (samples (k, N) float64, channel names)}, freq)``.

    Formats: .npz with arrays ``gyro`` (N, 3) rad/s, ``accel`` (N, 3) m/s^2 (any other (N,) or (N, k) array
    is one more sensor) and ``freq``; .npy, one array (N,) or (N, k); .csv with a header, columns grouped into
    sensors by the prefix before '_' (``gyro_x``, ...), a ``t``/``time`` column (s) giving the rate if `freq`
    is not given. An explicit `freq` (Hz) overrides the file's.
    """
    p = pathlib.Path(data)
    if not p.is_file():
        raise bad_input(_WHERE, "data", str(data), "an existing .npz, .npy or .csv file")
    sensors, file_freq = {}, None
    suffix = p.suffix.lower()
    if suffix == ".npz":
        for k, a in read_npz(p, _WHERE).items():
            if k == "freq":
                if a.size != 1:
                    raise bad_input(f"{_WHERE}: {p}", "freq.shape", a.shape, "a scalar, the sampling rate in Hz")
                file_freq = float(a.reshape(()))
            elif a.ndim in (1, 2) and a.shape[0] > 3:
                sensors[k] = a.reshape(a.shape[0], -1)
    elif suffix == ".npy":
        a = read_npy(p, _WHERE)
        if a.ndim not in (1, 2):
            raise bad_input(_WHERE, f"{p.name} shape", a.shape, "(N,) or (N, channels)")
        sensors["data"] = a.reshape(a.shape[0], -1)
    elif suffix == ".csv":
        tab = np.genfromtxt(p, delimiter=",", names=True)
        if tab.dtype.names is None or tab.size < 4:
            raise bad_input(_WHERE, p.name, "no header or too few rows", "a CSV with a header row and samples")
        cols = list(tab.dtype.names)
        tcol = next((c for c in cols if c.lower() in ("t", "time")), None)
        if tcol is not None:
            file_freq = 1.0 / float(np.median(np.diff(tab[tcol])))
        groups: dict[str, list[str]] = {}
        for c in cols:
            if c != tcol:
                groups.setdefault(c.split("_")[0] if "_" in c else "data", []).append(c)
        sensors = {g: np.stack([tab[c] for c in cs], -1) for g, cs in groups.items()}
    else:
        raise bad_input(_WHERE, "data", str(data), "a .npz, .npy or .csv file")
    if not sensors:
        raise bad_input(_WHERE, p.name, "no sample arrays", "arrays such as gyro (N, 3) and accel (N, 3)")
    f = freq if freq is not None else file_freq
    if f is None:
        raise TorchinsError(f"{_WHERE}: {p}: no sampling rate: expected --freq (the freq argument in Python), "
                            f"the rate in Hz, since {_NO_RATE[suffix]}")
    out = {s: (np.ascontiguousarray(a.T, dtype=np.float64), _channel_names(s, a.shape[1])) for s, a in sensors.items()}
    return out, float(f)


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


def calibrate_command(data, freq=None, model: str = "WN + 2*AR1", method: str = "both", out="calibration",
                      channels=None, seed: int = 0, robust: bool = False) -> str:
    """Calibrate every channel of a static recording and write models and figures to `out`.

    Args:
        data: path of a .npz/.npy/.csv recording (see `load_recording`).
        freq: sampling rate in Hz when the file does not give it (or to override it).
        model: GMWM model for each channel, e.g. "WN + 2*AR1".
        method: "gmwm", "avlr" (automatic WN + RW regions, `avlr_auto`) or "both" (the default, as in the CLI).
        out: output folder: ``models.yaml``, ``models.json`` and one ``<sensor>_wv.png`` (and, with AVLR,
            ``<sensor>_av.png``) per sensor.
        channels: sensors ("gyro") or channels ("gyro x") to calibrate; all by default.
        seed: seed of the GMWM random starts. robust: robust wavelet variance.
    Returns:
        A short text summary, one line per channel and method.
    """
    if method not in ("gmwm", "avlr", "both"):
        raise bad_input(_WHERE, "method", method, "'gmwm', 'avlr' or 'both'")
    sensors, f = load_recording(data, freq)
    sensors = _select(sensors, channels)
    for sensor in sensors:  # each names its figures <sensor>_wv.png: never a path out of the output folder
        if component_problem(sensor):
            raise bad_input(_WHERE, f"{pathlib.Path(data).name}: array name", sensor, component_problem(sensor))
    outdir = pathlib.Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    report = {"source": str(data), "freq": f, "method": method, "sensors": {}}
    lines = []
    for sensor, (x, names) in sensors.items():
        wv = wavelet_variance(x, f, robust=robust)
        entry = {"unit": _UNITS.get(sensor), "channels": names, "n": int(x.shape[1])}
        fit = avl = av = None
        if method in ("gmwm", "both"):
            fit = gmwm(wv, model, seed=seed)
            entry["gmwm"] = {"model": _models_dict(fit.models), "strings": [m.to_string() for m in fit.models],
                             "objective": fit.objective.tolist(), "requested": model}
            lines += [f"{n}: GMWM {m!r} (objective {float(o):.4g})" for n, m, o in zip(names, fit.models, fit.objective)]
        if method in ("avlr", "both"):
            av = allan_variance(x, f)
            avl = [avlr_auto(av[i]) for i in range(len(names))]
            entry["avlr"] = {"model": _models_dict([a.model for a in avl]), "strings": [a.model.to_string() for a in avl],
                             "coefficients": [a.coefficients for a in avl], "regions": [a.regions for a in avl],
                             "notes": [list(a.notes) for a in avl]}
            lines += [f"{n}: AVLR {a.model!r}" for n, a in zip(names, avl)]
        report["sensors"][sensor] = entry
        _figures(outdir, sensor, wv, fit, avl, av, names, _UNITS.get(sensor))
    write_text(outdir / "models.json", json.dumps(report, indent=2))
    import yaml

    write_text(outdir / "models.yaml", yaml.safe_dump(report, sort_keys=False))
    lines.append(f"wrote {outdir / 'models.yaml'}, {outdir / 'models.json'} and figures")
    return "\n".join(lines)


def _figures(outdir, sensor, wv, fit, avl, av, names, unit):
    from matplotlib.figure import Figure

    from .plot import plot_av, plot_wv

    k = len(names)
    fig = Figure(figsize=(5.0 * k, 4.2), layout="constrained")
    for i, ax in enumerate(fig.subplots(1, k, squeeze=False)[0]):
        others = {"AVLR": avl[i]} if (avl and fit is not None) else None
        plot_wv(wv, fit if fit is not None else (avl[i] if avl else None), series=i, ax=ax, unit=unit,
                title=names[i], others=others)
    write_figure(outdir / f"{sensor}_wv.png", fig, dpi=110)
    if avl:
        fig = Figure(figsize=(5.0 * k, 4.2), layout="constrained")
        for i, ax in enumerate(fig.subplots(1, k, squeeze=False)[0]):
            plot_av(av, avl[i], series=i, ax=ax, unit=unit, title=names[i])
        write_figure(outdir / f"{sensor}_av.png", fig, dpi=110)
