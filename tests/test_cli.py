"""The command line itself: its summary lines, ``--version``, each subcommand's usage on its errors, and
what ``--config`` accepts."""

from __future__ import annotations

from pathlib import Path

import pytest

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


def test_version_prints_the_package_version(run_cli, capsys):
    import airvla_synth

    assert run_cli("--version") == 0
    assert capsys.readouterr().out.strip() == f"airvla-synth {airvla_synth.__version__}"


@pytest.mark.parametrize("argv, usage", [
    (("run", "--config", "ci_tiny", "--no-such-flag"), "usage: airvla-synth run "),
    (("evaluate", "policy=hover", "--nope"), "usage: airvla-synth evaluate "),
    (("scene", "init", "my_room", "--bogus"), "usage: airvla-synth scene init "),
    (("merge",), "usage: airvla-synth merge "),
])
def test_a_subcommands_usage_error_prints_that_subcommands_usage(run_cli, capsys, argv, usage):
    assert run_cli(*argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(usage), err
    command = usage.removeprefix("usage: ").strip()
    assert f"{command}: error:" in err
    assert "COMMAND ..." not in err  # not the top-level usage


def test_config_may_name_a_scene_without_a_config_file(tmp_path, monkeypatch):
    import airvla_synth.config as config_module
    from airvla_synth.config import load_config
    from airvla_synth.errors import InputError
    from airvla_synth.scene.spec import SCENES_DIR

    monkeypatch.setattr(config_module, "CONFIG_DIR", tmp_path / "configs")  # no configs/gate_right.yaml
    cfg = load_config("gate_right")  # a scene name: that scene with the defaults
    assert cfg.scene == "gate_right" and cfg.sources == (str(config_module.DEFAULT_CONFIG),)
    assert cfg.episodes == load_config().episodes and cfg.work_path == Path("outputs") / "gate_right"
    room = tmp_path / "my_room"  # a scene folder as `scene init` writes it, by path
    room.mkdir()
    (room / "scene.yaml").write_text((SCENES_DIR / "ci_tiny" / "scene.yaml").read_text())
    assert Path(load_config(str(room), ["seed=3"]).scene) == room and load_config(str(room)).seed == 0
    with pytest.raises(InputError) as exc:
        load_config("no_such_room")
    assert "no_such_room" in str(exc.value) and "scene" in str(exc.value)
