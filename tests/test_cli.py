"""The command line itself: its summary lines, ``--version``, each subcommand's usage on its errors, and
what ``--config`` accepts."""

from __future__ import annotations

from pathlib import Path

from airvla_synth.commands.run import summary_line
from airvla_synth.stages.report import RunResult


def _result(report: Path | None) -> RunResult:
    return RunResult(dataset=Path("outputs/x/dataset"), report=report, episodes=3, frames=150, attempts=4,
                     rejected={"collision": 1}, executor="inline", workers=1)


def test_run_summary_names_the_report_only_when_one_was_written():
    with_report = summary_line(_result(Path("outputs/x/report.json")))
    assert with_report.startswith("3 episodes (150 frames) -> outputs/x/dataset; 4 attempts, rejected: collision 1")
    assert with_report.endswith("; report outputs/x/report.json")
    without = summary_line(_result(None))  # run --no-report, export
    assert "report" not in without and without.endswith("inline x 1")
