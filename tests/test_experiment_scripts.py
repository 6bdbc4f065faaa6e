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


def test_paper_verdicts_follow_their_rules():
    """The verdict rules of the paper studies' results (fixed before the runs): a claimed size agrees within a
    third of its excess when significant in every draw; similarity within [90, 110]%; signs in every draw."""
    from paper_common import sign_verdict, similar_verdict, size_verdict

    from torchins.study.uncertainty import Estimate

    above = [Estimate(140, 130, 150), Estimate(160, 150, 170)]
    mixed = [Estimate(140, 95, 150), Estimate(160, 150, 170)]
    assert size_verdict(150, 160, above) == "agrees"  # +60 vs +50: within 50 / 3
    assert size_verdict(150, 120, above).startswith("AVLR worse, by less")
    assert size_verdict(150, 300, above).startswith("AVLR worse, by more")
    assert size_verdict(150, 160, mixed).startswith("partly")
    assert size_verdict(150, 101, [Estimate(101, 98, 104)]).startswith("differs")
    assert similar_verdict([95, 104, 109]) == "agrees" and similar_verdict([95, 130]).startswith("differs (up to +30")
    assert sign_verdict([above, above]) == "agrees" and sign_verdict([above, mixed]) == "partly"
    below = [Estimate(-20, -25, -15)] * 2
    assert sign_verdict([below], ref=0.0, below=True) == "agrees"
    assert sign_verdict([[Estimate(-2, -6, 2)]], ref=0.0, below=True) == "differs"
