"""The prepared device and memory scripts of experiments/ run (tiny sizes, on the CPU)."""
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))


def test_gpu_check_runs_on_the_cpu(tmp_path, capsys):
    import gpu_check

    assert gpu_check.main(["--device", "cpu", "--quick", "--out", str(tmp_path / "g.json")]) == 0
    out = capsys.readouterr().out
    assert "replicate-steps/s" in out and "time-averaged NEES" in out
    assert (tmp_path / "g.json").is_file()


def test_peak_memory_of_a_600_s_run_of_1024_replicates_is_under_2_gb():
    """24 error states, 100 Hz, 1 Hz outputs: the noise is streamed, only the outputs grow with the flight."""
    import memory_check

    m = memory_check.measure(1024, 600.0)
    assert m["peak_mb"] < 2048, m
    # what is not outputs (interpreter, torch, working buffers) stays a fraction of the limit
    assert m["peak_mb"] - m["import_mb"] < 2 * m["outputs_mb"] + 512, m
