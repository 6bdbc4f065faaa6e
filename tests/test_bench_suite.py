"""Benchmark suite: filter throughput over B x error states x dtype x backend, `run_bench`, `torchins bench`.

Run the timings with `python -m pytest tests/test_bench_suite.py --benchmark-enable` (5 s figure-eight, B up
to 4096); each benchmark stores its replicate-steps/s in `extra_info`. Without --benchmark-enable every case
runs once as a plain test on a 0.3 s trajectory, without B = 4096.
"""
import json
import pathlib
import subprocess
import sys

import pytest
import torch

from torchins import bench
from torchins.cli import main
from torchins.errors import TorchinsError
from torchins.statespace import build_state_space

BACKENDS = bench.backends()
ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def native_unavailable(recordings) -> str | None:
    """Why the native filter cannot run a float64 CPU case here (None when it can)."""
    try:
        bench.run_filter(bench.trajectory(20), recordings[15], bench.filter_model(15), 1, "float64", "cpu", "native")
    except TorchinsError as e:
        if "unavailable" not in str(e):
            raise
        return str(e)
    return None


@pytest.fixture(scope="module")
def recordings():
    return {s: bench.recorded_noise(bench.filter_model(s), n_samples=2**13) for s in bench.STATES}


@pytest.mark.parametrize("states", bench.STATES)
def test_models_have_the_stated_error_states(states):
    assert 9 + build_state_space(bench.filter_model(states)).n == states
    with pytest.raises(TorchinsError, match="states"):
        bench.filter_model(states + 1)


def test_trajectory_has_the_requested_imu_steps():
    for steps in (20, 29, 499):
        assert bench.imu_steps(bench.trajectory(steps)) == steps


@pytest.mark.parametrize("backend", BACKENDS, ids=[b or "engine" for b in BACKENDS])
@pytest.mark.parametrize("dtype", bench.DTYPES)
@pytest.mark.parametrize("states", bench.STATES)
@pytest.mark.parametrize("B", bench.BATCHES)
def test_bench_filter_grid(benchmark, request, recordings, B, states, dtype, backend):
    if benchmark.disabled and B == max(bench.BATCHES):
        pytest.skip("B = 4096 runs only with --benchmark-enable")
    traj = bench.trajectory(29 if benchmark.disabled else 499)
    model, truth = bench.filter_model(states), recordings[states]

    def go():
        return bench.run_filter(traj, truth, model, B, dtype, "cpu", backend)

    if backend in ("native", "shared-gain"):
        why = request.getfixturevalue("native_unavailable")
        if dtype != "float64":
            with pytest.raises(TorchinsError, match="native"):
                go()
            pytest.skip("the native filter computes in float64 only")
        if why:
            pytest.skip(why)
    r = benchmark.pedantic(go, rounds=1 if B < 1024 else 2, iterations=1, warmup_rounds=0)
    E = len(r.times)
    assert r.position_error.shape == (B, E, 3) and r.covariance.shape == (B, E, 6, 6)
    assert r.sensor_states.shape == (B, E, states - 9) and r.covariance.dtype == getattr(torch, dtype)
    assert bool(torch.isfinite(r.covariance).all()) and bool(torch.isfinite(r.position_error).all())
    diag = torch.diagonal(r.covariance, dim1=-2, dim2=-1)
    assert bool((diag > 0).all())
    if backend is not None:
        cfg = r.metadata["config"]
        assert cfg["backend"] == ("native" if backend == "shared-gain" else backend)
        assert cfg["shared_gain"] == (backend == "shared-gain")
    bench.check_result(r, B, states)
    if benchmark.stats is not None:
        benchmark.extra_info["replicate_steps_per_s"] = B * bench.imu_steps(traj) / benchmark.stats.stats.min


def test_check_result_rejects_wrong_counts_and_non_finite(recordings):
    r = bench.run_filter(bench.trajectory(20), recordings[15], bench.filter_model(15), 2, "float64", "cpu", None)
    bench.check_result(r, 2, 15)
    with pytest.raises(TorchinsError, match="expected 3 runs of 15"):
        bench.check_result(r, 3, 15)
    with pytest.raises(TorchinsError, match="expected 2 runs of 24"):
        bench.check_result(r, 2, 24)
    r.covariance[1, 0, 0, 0] = float("nan")
    with pytest.raises(TorchinsError, match="non-finite"):
        bench.check_result(r, 2, 15)


def test_scaled_timing_grows_to_the_target_and_keeps_the_best():
    calls = []

    def run(n):  # 1 ms per unit, and the first two calls (warm-up, first measure) cost 5 s more
        calls.append(n)
        return n * 1e-3 + (5.0 if len(calls) <= 2 else 0.0)

    n, best = bench.scaled_timing(run, 10, 10**6, target_s=1.0, repeats=3)
    assert n == 10 and best == pytest.approx(0.01) and calls == [10] * 4  # warm-up, 5.01 s (enough), 2 repeats
    calls.clear()
    n, best = bench.scaled_timing(lambda n: calls.append(n) or n * 1e-3, 10, 10**6, target_s=1.0, repeats=2,
                                  quantum=64)
    assert n % 64 == 0 and n * 1e-3 >= 0.5 and best == pytest.approx(n * 1e-3)
    assert calls[:2] == [64, 64] and calls[-2:] == [n, n]
    n, _ = bench.scaled_timing(lambda n: n * 1e-9, 10, 1000, target_s=1.0, repeats=1)
    assert n == 1000  # capped


TINY = dict(batches=(2,), states=(15,), dtypes=("float64",), noise_batches=(1,), wv_samples=2**12,
            gmwm_samples=2**12, paper_runs=2, paper_duration=4.0)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "sub" / "bench.json"
    logged = []
    rows = bench.run_bench(out=out, target_s=0.02, repeats=1, log=logged.append, _grid_override=TINY)
    return rows, out, logged


def test_run_bench_rows(tiny):
    rows, _, logged = tiny
    assert logged == list(rows) and bench.planned_rows(_grid_override=TINY) == len(rows)  # the progress total
    assert [r["section"] for r in rows] == ["filter"] * len(BACKENDS) + ["noise", "calibration", "calibration",
                                                                         "scenario"]
    for r in rows:
        assert tuple(r) == bench.COLUMNS
        if r["throughput"] is not None:
            assert r["note"] == "" or r["section"] == "scenario"
            assert r["seconds"] > 0 and r["throughput"] > 0 and r["size"] >= 1
    for r in rows[: len(BACKENDS)]:
        if r["throughput"] is None:  # the native filter could not run here: the row says why
            assert r["backend"] in ("native", "shared-gain") and r["note"].startswith("skipped: ") and r["B"] is None
            continue
        assert r["B"] == 2 and r["states"] == 15 and r["dtype"] == "float64" and r["unit"] == bench.STEP_UNIT
        assert r["throughput"] == pytest.approx(r["B"] * r["size"] / r["seconds"])
    noise = rows[-4]
    assert noise["size"] % 4096 == 0 and noise["throughput"] == pytest.approx(3 * noise["size"] / noise["seconds"])
    assert rows[-3]["size"] == 2**12 and rows[-1]["B"] == 2 and rows[-1]["size"] == 399
    assert "GMWM fit" in rows[-1]["note"] and "Monte-Carlo" in rows[-1]["note"]


def test_run_bench_json_and_table(tiny):
    rows, out, _ = tiny
    saved = json.loads(out.read_text())
    assert saved["rows"] == list(rows) and saved["machine"] == rows.machine
    m = rows.machine
    assert m["logical_cores"] >= 1 and m["torch"] == torch.__version__ and m["device"] == "cpu"
    assert m["backends"] == [b or "torch" for b in BACKENDS] and m["torch_threads"] >= 1 and m["cpu"]
    text = bench.format_table(rows)
    lines = text.splitlines()
    assert m["date"] in lines[0] and f"{m['logical_cores']} logical cores" in lines[1]
    head = next(i for i, ln in enumerate(lines) if ln.startswith("section"))
    assert lines[head].split() == ["section", "case", "backend", "size", "best", "s", "throughput", "unit", "note"]
    assert len(lines) == head + 2 + len(rows)
    for ln, r in zip(lines[head + 2 :], rows):
        assert ln.startswith(r["section"]) and r["case"] in ln and (r["unit"] or "") in ln and r["backend"] in ln
        assert len(ln) < 250


def test_native_skip_row_names_the_reason():
    if "native" not in BACKENDS:
        pytest.skip("monte_carlo has no native backend here")
    rows = bench.run_bench(target_s=0.01, repeats=1, _grid_override=dict(TINY, dtypes=("float32",),
                                                                         sections=("filter",)))
    skipped = [r for r in rows if r["backend"] == "native"]
    assert len(skipped) == 1 and skipped[0]["throughput"] is None and skipped[0]["note"].startswith("skipped: ")
    assert "float64" in skipped[0]["note"] or "compil" in skipped[0]["note"]
    assert "skipped" in bench.format_table(rows)


def test_run_bench_bad_input():
    with pytest.raises(TorchinsError, match="device"):
        bench.run_bench(device="tpu")
    with pytest.raises(TorchinsError, match="_grid_override"):
        bench.run_bench(_grid_override=dict(sizes=1))
    with pytest.raises(TorchinsError, match="repeats"):
        bench.run_bench(repeats=0)
    with pytest.raises(TorchinsError, match="target_s"):
        bench.run_bench(target_s=-1.0)
    if not torch.cuda.is_available():
        with pytest.raises(TorchinsError, match="no CUDA"):
            bench.run_bench(device="cuda")


def test_cli_bench(capsys, tmp_path, monkeypatch):
    seen = {}

    def fake(quick, out, device, log):
        seen.update(quick=quick, out=out, device=device)
        return bench.BenchRows([bench._row("noise", "fake case", throughput=1.5e6, unit="samples/s")])

    monkeypatch.setattr(bench, "run_bench", fake)
    assert main(["bench", "--quick", "--out", str(tmp_path / "b.json")]) == 0
    assert seen == dict(quick=True, out=str(tmp_path / "b.json"), device="cpu")
    out = capsys.readouterr().out
    assert "fake case" in out and "1.5 M" in out
    monkeypatch.undo()
    assert main(["bench", "--device", "tpu"]) == 2
    assert "torchins: error:" in capsys.readouterr().err


def test_cli_bench_names_the_device_flag_and_its_values(capsys):
    for device in ("gpu", "cpu:0", ""):
        assert main(["bench", "--device", device]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line == (f"torchins: error: bench: --device (device in Python) = {device!r}: expected cpu, cuda or "
                        "cuda:N (N: the index of a CUDA device)")
    if not torch.cuda.is_available():
        assert main(["bench", "--device", "cuda:1"]) == 2
        assert "--device (device in Python) = 'cuda:1': expected cpu: torch sees no CUDA device here" in \
            capsys.readouterr().err
    else:
        n = torch.cuda.device_count()
        with pytest.raises(TorchinsError, match=f"expected cpu, cuda or cuda:0 to cuda:{n - 1}"):
            bench.run_bench(device=f"cuda:{n}")


def test_cli_bench_help():
    p = subprocess.run([sys.executable, "-m", "torchins", "bench", "--help"], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert p.returncode == 0 and "--quick" in p.stdout and "--device" in p.stdout and "--out" in p.stdout
