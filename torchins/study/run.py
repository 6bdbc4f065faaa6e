"""`run_scenario`: a scenario or study file validated, run as a study into its output folder, and reported.

    from torchins.study import run_scenario
    print(run_scenario("quickstart", n_runs=20))   # writes torchins-out/quickstart/
"""
from __future__ import annotations

__all__ = ["default_out", "report_files", "run_scenario"]

import pathlib
import re
import sys
from typing import Sequence

from ..config import output_problem
from ..errors import TorchinsError
from ..scenario import Scenario, load_scenario, slug_of
from ..sizing import allow_large
from .report import report
from .runner import raise_failures, run_study


def default_out(sc: Scenario) -> pathlib.Path:
    """The output folder of a study when none is given: torchins-out/<name>."""
    return pathlib.Path("torchins-out") / slug_of(sc.name)


def report_files(text: str) -> list[str]:
    """The files `torchins.study.report` wrote, as named in the folder, given the Markdown text it returned:
    report.md, report.html, summary.csv and the figures the text shows."""
    figures = re.findall(r"^!\[[^\]]*\]\(([^)]+)\)", text, flags=re.M)
    return ["report.md", "report.html", "summary.csv", *dict.fromkeys(figures)]


def run_scenario(config: str | pathlib.Path | Scenario, out: str | pathlib.Path | None = None,
                 n_runs: int | None = None, seed: int | None = None, device: str | None = None,
                 progress: bool = True, overrides: Sequence[str] = (), instances: int | Sequence[int] | None = None,
                 executor: object = None, overwrite: bool = False, force: bool = False,
                 written: list | None = None) -> str:
    """Validate a scenario file, run every cell not yet in `out`, write the report; return its summary text.

    Args:
        config: a scenario or study file, a built-in name (`torchins.scenario.builtin_scenarios`) or a `Scenario`.
        out: the output folder (default torchins-out/<name>; layout in `torchins.study.store`).
        n_runs, seed, device, overrides, instances: as `torchins.scenario.load_scenario`.
        progress: stderr progress lines.
        executor, overwrite, force: as `torchins.study.run_study`.
        written: called with the line naming the folder and the files written (default: that line goes to
            stderr when `progress`).

    Returns:
        The summary text of the report (Markdown); the report itself is in `out` (report.md, report.html, figures).

    Raises:
        TorchinsError: an invalid file (the message names the key), a folder holding another study, failed cells.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as out:
        ...     text = run_scenario("quickstart", out=out, n_runs=2, progress=False,
        ...                         overrides=["trajectory.duration=4", "gnss.outages=[]"])
        >>> text.startswith("# quickstart")
        True
    """
    with allow_large(force):
        sc = load_scenario(config, n_runs=n_runs, seed=seed, device=device, overrides=overrides, instances=instances)
    out = pathlib.Path(out) if out is not None else default_out(sc)
    problem = output_problem(out)
    if problem:
        raise TorchinsError(f"{out}: expected {problem}")
    summary = run_study(sc, out, executor=executor, progress=progress, overwrite=overwrite, force=force)
    text = report(out)
    line = (f"wrote {out}/: {', '.join(report_files(text))}, cells/ ({summary.ran} cells run now, {summary.skipped} "
            "found finished)")
    if written is not None:
        written(line)
    elif progress:
        sys.stderr.write(line + "\n")
    raise_failures(summary)
    return text
