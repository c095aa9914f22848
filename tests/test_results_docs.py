"""The committed study, its report and the docs that quote it agree: no run is left out of the report, and
the run count the README and docs/results.md give is the count committed."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "benchmarks" / "results" / "study_tasks"
PLANNED = 60  # benchmarks/results/study_tasks/PLAN.md: 4 tasks x 2 methods x 5 seeds + 4 ablations x 5 seeds


#: each committed report of the study, and the study directories it was written from
REPORTS = {
    STUDY: [STUDY],
    STUDY / "combined": [STUDY, ROOT / "benchmarks" / "results" / "study_utd1"],  # with door-unlock's OT / OT+ADS
}


def committed_runs(directory: Path = STUDY) -> set[tuple[str, str, int]]:
    return {
        (p.parts[-4], p.parts[-3], int(p.parts[-2].removeprefix("seed"))) for p in directory.glob("*/*/seed*/eval.csv")
    }


def reported_runs(report: Path) -> set[tuple[str, str, int]]:
    table = json.loads((report / "report.json").read_text())["table"]
    return {(e["task"], e["method"], seed) for e in table for seed in e["seeds"]}


@pytest.mark.parametrize("report", list(REPORTS), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_each_committed_report_covers_every_committed_run(report: Path):
    sources = REPORTS[report]
    assert reported_runs(report) == set().union(*(committed_runs(d) for d in sources)), (
        f"{report.relative_to(ROOT)}/report.json is stale: regenerate it with `python -m benchmarks.report "
        f"{' '.join(d.relative_to(ROOT).as_posix() for d in sources)} --out {report.relative_to(ROOT).as_posix()}` "
        "(docs/results.md has each report's full command)"
    )


@pytest.mark.parametrize("doc", ["README.md", "docs/results.md"])
def test_the_docs_quote_the_committed_run_count(doc: str):
    n = len(committed_runs())
    counts = {int(m) for m in re.findall(rf"\b(\d+) of {PLANNED}\b", (ROOT / doc).read_text())}
    assert counts == {n}, f"{doc} says {sorted(counts)} of {PLANNED} study runs, {n} are committed"


def test_the_readme_is_a_front_door():
    """At most 200 lines: the two commands, the results opening with the env-reward ceiling, and links (to
    files that exist) for the rest."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert "bash scripts/install.sh && bash scripts/main_job.sh\n.venv/bin/python -m pytest\n" in text
    assert text.split("\n## Results\n", 1)[1].lstrip().startswith("**The ceiling first")
    targets = {m for m in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text) if not m.startswith("http")}
    assert {"docs/results.md", "docs/quickstart.md", "CITATION.cff"} <= targets
    assert not [t for t in sorted(targets) if not (ROOT / t).exists()]
