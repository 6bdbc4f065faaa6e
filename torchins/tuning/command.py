"""`torchins tune CONFIG` (experimental): tune a filter sensor model from a YAML file.

The file is a scenario file (see `torchins.scenario`: trajectory, gnss, truth, calibration, initial, ...)
with one more section, `tuning`:

    tuning:
      instance: 0                 # instance of a sweep to tune for
      init: avlr                  # avlr | gmwm (fitted as the scenario's calibration says) | truth | {gyro, accel}
      structure: {gyro: "WN + 2*AR1", accel: "WN"}   # optional: the filter's structure (default: init's)
      learn: ["gyro.*"]           # parameter name patterns (default all); freeze: [...] removes some
      tie_axes: true              # the three axes of a sensor share their parameters
      ar1: variance               # AR1s learned as (phi, stationary variance), or sigma2: (phi, innovation)
      losses: [nll]               # nll, nll@outage, mse:orientation@outage, innovation, or {kind, where, ...}
      train: {runs: 32, seed: 1, resample: true}   # resample: fresh replicates every iteration;
                                                   # + static: [recordings] to train on real noise
      validation: {runs: 32, seed: 2}     # + static: [other recordings]
      start: 0                    # s, burn-in without gradient before the losses count
      window: null                # s, truncated back-propagation window (null: exact gradient)
      checkpoint: 100             # samples per checkpointed segment (0: off)
      iterations: 20
      lr: 0.1
      lr_decay: 1.0               # factor on lr after every iteration
      clip: 1.0
      patience: 5
      heldout: {runs: 16, seed: 3}        # the final comparison's replicates (+ static: [recordings])

Writes `tuned_model.yaml` (the tuned filter model, as a scenario filter entry, plus the starting model and
the validation losses), `history.json`, `learning_curve.png` and `heldout.md` into the output folder.
heldout.md compares the tuned model with the starting one and, when the truth is a model, the true one on
held-out replicates (their own seed, ids after those of training and validation, the same for every model):
the objective, nll, position and attitude errors in the outages, mean NEES and coverage, with Monte-Carlo
intervals and paired ratios against the starting model (`torchins.tuning.train.heldout_comparison`).
"""
from __future__ import annotations

__all__ = ["TUNING_KEYS", "tune_command"]

import json
import pathlib

from ..config import Section, load_yaml
from ..errors import TorchinsError, describe
from ..files import write_text
from .engine import TuningProblem
from .losses import as_losses
from .params import LearnableModel, matches, model_yaml
from .train import heldout_comparison, heldout_table, plot_learning_curve, train

TUNING_KEYS = ("instance", "init", "structure", "learn", "freeze", "tie_axes", "ar1", "losses", "train", "validation",
               "start", "window", "checkpoint", "iterations", "lr", "lr_decay", "clip", "patience", "heldout")


def _model_section(sec: Section, key: str, freq: float):
    from ..processes import SensorModel
    from ..statespace import ImuModel

    s = sec.section(key)
    s.check_keys(["gyro", "accel"], required=["gyro", "accel"])
    try:
        return ImuModel(gyro=SensorModel(s.string("gyro")), accel=SensorModel(s.string("accel")))
    except TorchinsError as e:
        raise s.error(None, str(e)) from None


def _patterns(sec: Section, key: str, default):
    v = sec.get(key, default)
    if not (isinstance(v, list) and all(isinstance(p, str) for p in v)):
        raise sec.error(key, f"got {describe(v)}: expected a list of parameter name patterns, e.g. ['gyro.*']")
    return v


def _learnable_model(t: Section, init, structure) -> LearnableModel:
    """The model to tune, as tuning.learn, freeze, tie_axes and ar1 say. Every learn pattern must name a
    parameter and freeze must leave one to learn: a pattern that matches nothing is a typo, and tuning would
    silently leave out what it meant."""
    learn, freeze = _patterns(t, "learn", ["*"]), _patterns(t, "freeze", [])
    try:
        model = LearnableModel.from_model(init, structure, learn=learn, freeze=freeze,
                                          tie_axes=t.boolean("tie_axes", False),
                                          ar1=t.string("ar1", "variance", choices=["variance", "sigma2"]))
    except TorchinsError as e:
        raise t.error(None, str(e)) from None
    names = [*model.names, *model.fixed_names]
    known = f"the model's parameters: {', '.join(names)}"
    for pattern in learn:
        if not any(matches(n, [pattern]) for n in names):
            raise t.error("learn", f"pattern {pattern!r} matches no parameter: expected patterns over {known}")
    if not model.names:
        raise t.error("freeze", f"{freeze} freezes every parameter that learn selects: expected at least one "
                                f"left to learn among {known}")
    return model


def _noise(sec: Section, default, freq: float):
    """The truth noise of a replicate set: the scenario's, or a pool of the listed static recordings."""
    from ..data import load_static
    from ..noise import StaticNoise
    from ..scenario import RecordingPool

    sec.check_keys(["runs", "seed", "static", "resample"])
    if "static" not in sec:
        return default, None
    names = sec.get("static")
    if isinstance(names, str):
        names = [names]
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        raise sec.error("static", f"got {describe(names)}: expected a list of static recordings")
    recs = []
    for n in names:
        try:
            r = load_static(n)
        except TorchinsError as e:
            raise sec.error("static", str(e)) from None
        if abs(r.freq - freq) > 1e-9 * freq:
            raise sec.error("static", f"{n} is recorded at {r.freq:g} Hz: expected the flight's {freq:g} Hz")
        recs.append(StaticNoise(r.gyro, r.accel, r.freq, name=r.name))
    return (recs[0] if len(recs) == 1 else RecordingPool(recs)), [r.gyro.name for r in recs]


def _init_model(sc, instance: int, spec, tsec: Section):
    from ..study import pipeline

    if isinstance(spec, dict):
        return _model_section(tsec, "init", float(sc.trajectory.freq)), "given"
    if spec == "truth":
        m = sc.truth_models[instance]
        if m is None:
            raise tsec.error("init", "truth: the truth is static recordings, which have no model")
        return m, "truth"
    if spec in ("avlr", "gmwm"):
        if sc.calibration is None or spec not in sc.calibration.methods:
            raise tsec.error("init", f"{spec}: expected calibration.methods to include {spec}")
        # the fit of the study's own filter of that method: its settings, seed and correlation-time bound
        name = next((n for n, f in sc.filters.items() if f.kind == spec), None)
        if name is None:
            raise tsec.error("init", f"{spec}: expected a {spec} filter (calibration.methods: {spec})")
        model, _, data = pipeline.filter_model(sc, instance, name)
        return model, f"{spec} ({data.source})"
    raise tsec.error("init", f"got {describe(spec)}: expected avlr, gmwm, truth or {{gyro: ..., accel: ...}}")


def tune_command(config_path, out=None, iterations: int | None = None, progress: bool = True,
                 overrides=()) -> str:
    """Tune the filter model of `config_path` (module docstring); write its outputs into `out` (default
    torchins-out/tune/<name>); return a summary. iterations: replaces tuning.iterations; overrides:
    `key.path=value` strings applied to the file first (YAML values)."""
    from ..scenario import _slug, apply_overrides, build_scenario

    path = pathlib.Path(config_path)
    raw = load_yaml(path)
    data = apply_overrides(raw.data, list(overrides), str(path))
    if "tuning" not in data:
        raise TorchinsError(f"{path}: tuning: missing required section (see `torchins.tuning.command`)")
    tdata = data.pop("tuning")
    sc = build_scenario(data, path)
    t = Section(tdata, str(path), "tuning")
    t.check_keys(TUNING_KEYS, required=["init"])
    freq = float(sc.trajectory.freq)
    instance = t.number("instance", 0, lo=0, integer=True)
    if instance >= len(sc.truth_models):
        raise t.error("instance", f"got {instance}: the scenario has {len(sc.truth_models)} instance(s)")
    init, init_text = _init_model(sc, instance, t.get("init"), t)
    structure = _model_section(t, "structure", freq) if "structure" in t else None
    try:
        losses = as_losses(t.get("losses", ["nll"]))
    except TorchinsError as e:
        raise t.error("losses", str(e)) from None
    tr, va, ho = t.section("train"), t.section("validation"), t.section("heldout")
    tr_noise, tr_static = _noise(tr, sc.noise[instance], freq)
    va_noise, va_static = _noise(va, sc.noise[instance], freq)
    ho_noise, ho_static = _noise(ho, va_noise, freq)
    if tr_static and va_static and set(tr_static) & set(va_static):
        raise t.error("validation.static", f"shares {sorted(set(tr_static) & set(va_static))} with train.static: "
                                           "expected disjoint recordings")
    if tr_static and ho_static and set(tr_static) & set(ho_static):
        raise t.error("heldout.static", f"shares {sorted(set(tr_static) & set(ho_static))} with train.static: "
                                        "expected recordings the model was not trained on")
    seeds = {"train.seed": tr.number("seed", 1, lo=0, integer=True),
             "validation.seed": va.number("seed", 2, lo=0, integer=True)}
    ho_seed, ho_runs = ho.number("seed", 3, lo=0, integer=True), ho.number("runs", 16, lo=1, integer=True)
    for key, seed in seeds.items():
        if ho_seed == seed:
            raise t.error("heldout.seed", f"got {ho_seed}, the {key}: expected a seed of its own (held-out replicates)")
    window = t.get("window")
    if window is not None:
        window = t.number("window", None, lo=0, lo_open=True)
    n_iter = iterations if iterations is not None else t.number("iterations", 20, lo=0, integer=True)
    model = _learnable_model(t, init, structure)
    try:
        kw = dict(p0=sc.initial, output_rate=sc.output_rate, dtype=sc.dtype, device=sc.device)
        start_model = model.export()
        problem = TuningProblem(sc.trajectory, sc.gnss, tr_noise, **kw)
        val_problem = TuningProblem(sc.trajectory, sc.gnss, va_noise, **kw)
        res = train(model, problem, losses, val_problem=val_problem,
                    train_runs=tr.number("runs", 32, lo=1, integer=True),
                    train_seed=seeds["train.seed"],
                    val_runs=va.number("runs", 32, lo=1, integer=True),
                    val_seed=seeds["validation.seed"],
                    iterations=n_iter, lr=t.number("lr", 0.1, lo=0, lo_open=True),
                    lr_decay=t.number("lr_decay", 1.0, lo=0, lo_open=True, hi=1.0),
                    resample=tr.boolean("resample", True),
                    clip=t.number("clip", 1.0, lo=0, lo_open=True) if t.get("clip", 1.0) is not None else None,
                    patience=t.number("patience", 5, lo=1, integer=True), start=t.number("start", 0.0, lo=0),
                    window=window, checkpoint=t.number("checkpoint", 100, lo=0, integer=True), progress=progress)
        # ids after every training and validation one: disjoint replicates whatever the seeds
        first = max(len(res.history) * tr.number("runs", 32, lo=1, integer=True),
                    va.number("runs", 32, lo=1, integer=True))
        models = {"start": start_model, "tuned": res.model.export()}
        truth = sc.truth_models[instance]
        if truth is not None and ho_noise is sc.noise[instance]:  # the true model is the held-out noise's
            models["true"] = truth
        heldout = heldout_comparison(TuningProblem(sc.trajectory, sc.gnss, ho_noise, **kw), models, res.losses,
                                     range(first, first + ho_runs), ho_seed, start=t.number("start", 0.0, lo=0))
    except TorchinsError as e:
        raise TorchinsError(f"{path}: tuning: {e}") from None

    outdir = pathlib.Path(out) if out is not None else pathlib.Path("torchins-out") / "tune" / _slug(sc.name)
    outdir.mkdir(parents=True, exist_ok=True)
    h0, hb = res.history[0], res.history[res.best_iteration]
    doc = {"name": sc.name, "experimental": True, "tuned": model_yaml(res.model.export()),
           "start": model_yaml(start_model), "init": init_text,
           "learned": list(res.model.names), "losses": [x.name for x in res.losses],
           "validation": {"start": dict(h0["val"]), "tuned": dict(hb["val"])},
           "best_iteration": res.best_iteration, "iterations": len(res.history) - 1}
    write_text(outdir / "tuned_model.yaml", _yaml(doc))
    write_text(outdir / "history.json", json.dumps(res.history, indent=1))
    plot_learning_curve(res.history, outdir / "learning_curve.png", title=f"{sc.name}: {', '.join(doc['losses'])}")
    table = heldout_table(heldout)
    write_text(outdir / "heldout.md", f"# {sc.name}: held-out comparison (start: {init_text})\n\n{table}")
    return "\n".join([f"tuned {sc.name} (experimental) from {init_text}", res.summary(),
                      f"gyro: {doc['tuned']['gyro']}", f"accel: {doc['tuned']['accel']}", "", table,
                      f"wrote {outdir}/tuned_model.yaml, history.json, learning_curve.png, heldout.md"])


def _yaml(doc: dict) -> str:
    import yaml

    return yaml.safe_dump(doc, sort_keys=False, width=10**6)  # model strings on one line each
