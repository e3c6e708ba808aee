"""The report written from the shipped database keeps every figure it carries: each number of
`docs/results.md` as the plan's report writes it (its percents, intervals, counts, budgets) is
recorded in data/report_figures.json, and the report written now must hold each as often.

Reworking the report's code may add figures and move them, never lose one. When the shipped
database gains runs, `python -m tests.league.studies.test_report_figures` records the figures of
the report written from it again.
"""

from __future__ import annotations

import collections
import json
import re
import shutil
import sys
from pathlib import Path

import pytest

from league.cli import main
from league.studies.reproduce import load_plan

REPO = Path(__file__).resolve().parents[3]
RECORDED = Path(__file__).parent / "data" / "report_figures.json"
FIGURE = re.compile(r"(?<![\w.])-?\d[\d,]*(?:\.\d+)?(?:%|e[+-]?\d+)?(?![\w])")


DATE = re.compile(r"\d{4}-\d{2}-\d{2}")  # the day it was written: not a figure


def figures(text: str) -> collections.Counter:
    return collections.Counter(FIGURE.findall(DATE.sub("", text)))


def written_report(folder: Path) -> str:
    """The plan's report, from a copy of the shipped database (its folder beside, as shipped)."""
    plan = load_plan(REPO / "presets" / "reproduce.toml")
    database = folder / "results.db"
    shutil.copyfile(REPO / plan.snapshot, database)
    out = folder / "report" / "results.md"
    assert main(["report", *plan.report_runs, "--db", f"sqlite:///{database}", "--out", str(out)]) == 0
    return out.read_text()


@pytest.mark.slow
def test_the_report_keeps_every_figure_it_carries(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(REPO)  # the database's locations are relative to the repository
    recorded = collections.Counter(json.loads(RECORDED.read_text()))
    now = figures(written_report(tmp_path))
    lost = {figure: n - now[figure] for figure, n in recorded.items() if now[figure] < n}
    assert not lost, f"figures the report no longer carries (figure: times lost): {lost}"
    assert sum(recorded.values()) > 5000  # the recording is of the whole report


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        counted = figures(written_report(Path(tmp)))
    RECORDED.write_text(json.dumps(dict(sorted(counted.items())), indent=0) + "\n")
    print(f"recorded {sum(counted.values())} figures ({len(counted)} distinct) in {RECORDED}", file=sys.stderr)
