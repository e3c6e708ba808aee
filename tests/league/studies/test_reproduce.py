"""`hcsp reproduce`: the plan printed up front, steps run once, the snapshot written and used."""

from __future__ import annotations

import json
import sys

import pytest
import sqlalchemy as sa

from league.cli import main
from league.store.db import open_database, read_session, write_session
from league.store.models import Run
from league.store.registry import create_run
from league.studies.reproduce import Step, commands, load_plan, run_plan, snapshot
from sim.errors import UserError
from tests.league.studies.test_experiments import flat_population

HCSP = [sys.executable, "-m", "league.cli"]


@pytest.fixture
def plan_file(tmp_path):
    a = flat_population(tmp_path / "a", "alpha", [1], [1.0])
    b = flat_population(tmp_path / "b", "beta", [2], [1.0])
    experiment = tmp_path / "h2h.toml"
    experiment.write_text(f'name = "tiny"\nkind = "head_to_head"\nepisodes = 4\nseeds = 1\ngames = 4\n'
                          f'subject = "{a}"\nsubject_label = "alpha"\n[opponents]\nbeta = "{b}"\n')
    plan = tmp_path / "plan.toml"
    plan.write_text(f'db = "sqlite:///{tmp_path}/live/results.db"\nsnapshot = "{tmp_path}/snapshot.db"\n'
                    f'report_out = "{tmp_path}/results.md"\nreport_runs = ["tiny"]\n'
                    f'[[steps]]\nkind = "skill"\nskill = "goto"\nsteps = 1000\n'
                    f'[[steps]]\nkind = "experiment"\npreset = "{experiment}"\n')
    return plan


def test_the_plan_is_printed_up_front_and_a_dry_run_creates_nothing(plan_file, tmp_path, capsys):
    assert main(["reproduce", "--plan", str(plan_file), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("plan: 2 steps; to run: ")
    assert "skill-goto" in out and "skipped (the shipped skills; --stage1 trains them)" in out
    assert "tiny" in out and "4 points" in out and "CPU h  to do" in out
    assert not (tmp_path / "live").exists() and not (tmp_path / "snapshot.db").exists()


def test_a_plan_runs_what_is_missing_once_writes_the_snapshot_and_resumes_from_it(plan_file, tmp_path, capsys):
    plan = load_plan(plan_file)
    assert run_plan(plan, hcsp=HCSP) == 0
    out = capsys.readouterr().out
    assert "hcsp eval experiment" in out and "tiny done in" in out and "hcsp report tiny" in out
    assert (tmp_path / "results.md").read_text().startswith("# Results")
    # the snapshot is one self-contained file holding what the live database holds
    engine = open_database(f"sqlite:///{tmp_path}/snapshot.db", create=False)
    with read_session(engine) as s:
        assert s.scalars(sa.select(Run.status).where(Run.name == "tiny")).one() == "done"
    engine.dispose()
    # again: nothing is played; a conclusion added to the finished experiment's preset reaches the report
    preset = tmp_path / "h2h.toml"
    preset.write_text(preset.read_text().replace("[opponents]", '[conclusions]\nbeta = "Alpha wins."\n[opponents]'))
    assert run_plan(plan, hcsp=HCSP) == 0
    again = capsys.readouterr().out
    assert "hcsp eval experiment" not in again and "CPU h  done" in again
    assert "tiny: done; what only the report shows (paper, conclusions, notes, tables) brought up to" in again
    assert "| Alpha wins. |" in (tmp_path / "results.md").read_text()
    assert run_plan(plan, hcsp=HCSP) == 0
    assert "brought up to" not in capsys.readouterr().out  # nothing changed since
    # on another machine: only the snapshot is there, and the plan goes on from it
    for f in (tmp_path / "live").iterdir():
        f.unlink()
    assert run_plan(plan, hcsp=HCSP) == 0
    moved = capsys.readouterr().out
    assert moved.startswith(f"started {tmp_path}/live/results.db from the snapshot")
    assert "hcsp eval experiment" not in moved


def test_a_league_step_runs_then_exports_each_population_and_is_done_only_when_exported(tmp_path):
    step = Step(kind="league", preset="presets/smoke.toml", artifacts="runs/x",
                exports=[{"population": "flat", "out": str(tmp_path / "flat")},
                         {"candidate": True, "out": str(tmp_path / "candidate")}])
    assert commands(step, "smoke", "sqlite:///db") == [
        ["league", "run", "presets/smoke.toml", "--db", "sqlite:///db", "--artifacts", "runs/x"],
        ["league", "export", "flat", "--run", "smoke", "--db", "sqlite:///db", "--out", str(tmp_path / "flat")],
        ["league", "export", "--candidate", "--run", "smoke", "--db", "sqlite:///db", "--out",
         str(tmp_path / "candidate")]]
    step.exports.pop()
    from league.running.config import load_config
    from league.studies.reproduce import describe

    name = load_config("presets/smoke.toml").run.name
    engine = open_database(f"sqlite:///{tmp_path}/league.db")
    with write_session(engine) as s:
        create_run(s, name).status = "done"
    plan = load_plan_text(tmp_path, step)
    assert describe(plan, engine)[0]["state"] == "started"  # done in the database, not yet exported
    (tmp_path / "flat").mkdir()
    (tmp_path / "flat" / "population.json").write_text(json.dumps({}))
    assert describe(plan, engine)[0]["state"] == "done"
    engine.dispose()


def load_plan_text(tmp_path, step):
    from league.studies.reproduce import Plan

    return Plan(db=f"sqlite:///{tmp_path}/league.db", snapshot=None, steps=[step])


@pytest.mark.parametrize("text, message", [
    ('[[steps]]\nkind = "league"\npreset = "presets/smoke.toml"\ncolour = 1\n', "steps.0.colour: unknown key"),
    ('[[steps]]\nkind = "league"\npreset = "presets/none.toml"\n', "preset files not found: presets/none.toml"),
    ('[[steps]]\nkind = "skill"\n', "names its skill"),
    ('[[steps]]\nkind = "league"\npreset = "presets/smoke.toml"\nexports = [{ population = "a", candidate = true, '
     'out = "x" }]\n', "names a population or sets candidate = true, not both"),
    ('[[steps]]\nkind = "race"\npreset = "presets/smoke.toml"\n', "steps.0.kind"),
])
def test_a_bad_plan_is_refused_naming_what_is_wrong(tmp_path, capsys, text, message):
    plan = tmp_path / "plan.toml"
    plan.write_text(text)
    assert main(["reproduce", "--plan", str(plan), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err


def test_the_snapshot_of_a_live_wal_database_holds_its_newest_rows(tmp_path):
    engine = open_database(f"sqlite:///{tmp_path}/live.db")
    with write_session(engine) as s:
        create_run(s, "newest")
    snapshot(tmp_path / "live.db", tmp_path / "copy.db")  # while the engine still holds the WAL open
    copy = open_database(f"sqlite:///{tmp_path}/copy.db", create=False)
    with read_session(copy) as s:
        assert s.scalars(sa.select(Run.name)).all() == ["newest"]
    copy.dispose()
    engine.dispose()


def test_the_shipped_plan_loads_and_every_step_it_names_parses(capsys, monkeypatch):
    from pathlib import Path

    from league.studies.reproduce import describe

    repo = Path(__file__).resolve().parents[3]
    monkeypatch.chdir(repo)
    plan = load_plan("presets/reproduce.toml")
    rows = describe(plan, None)  # every league and experiment preset parses
    names = [r["name"] for r in rows]
    assert {"baseline-sp-equal", "hcsp-headline", "hcsp-equal-budget", "stage2-seed3", "stage3-seed3",
            "ablation-reallocation-equal-transitions"} <= set(names)
    assert len(set(names)) == len(names)
    # every step costs something, but the rows that take the games a league run's finish played
    # (the ablations' rows, and the independent runs' taken together)
    free = {r["name"] for r in rows if r["cpu_hours"] == 0}
    assert free and all(name.endswith("-against-stage2") for name in free), free
    assert "independent-stage3-against-stage2" in free


def test_an_experiment_drawing_from_populations_not_exported_yet_is_planned_from_its_draw(tmp_path):
    from league.studies.experiment_config import load_experiment
    from league.studies.reproduce import planned_experiment

    preset = tmp_path / "drawn.toml"
    preset.write_text('name = "drawn"\nkind = "nash_averaging"\nepisodes = 100\nseeds = 2\n'
                      '[policies]\nbot = "bot"\n[draw]\ncount = 10\n'
                      f'[draw.from]\na = "{tmp_path}/later/population.json"\n')
    name, points, hours = planned_experiment(str(preset), load_experiment)
    assert (name, points) == ("drawn", 55 * 100 * 2) and hours > 0  # 11 policies: 55 pairs
    with preset.open("a") as f:  # two scored sides play the 11 each
        f.write(f'[scored]\ns1 = "{tmp_path}/later/population.json"\ns2 = "{tmp_path}/later/population.json"\n')
    assert planned_experiment(str(preset), load_experiment)[1] == (55 + 2 * 11) * 100 * 2
    preset.write_text('name = "broken"\nkind = "nash_averaging"\nepisodes = 2\n')  # no draw: its own error
    with pytest.raises(UserError, match="episodes"):
        planned_experiment(str(preset), load_experiment)


def test_an_experiment_that_reuses_another_is_planned_without_the_matchups_that_one_plays(tmp_path):
    from league.studies.experiment_config import load_experiment
    from league.studies.reproduce import planned_experiment

    draw = f'[draw]\ncount = 4\nseed = 7\n[draw.from]\na = "{tmp_path}/later/population.json"\n'
    first, second = tmp_path / "first.toml", tmp_path / "second.toml"
    first.write_text('name = "first"\nkind = "nash_averaging"\nepisodes = 100\nseeds = 2\n' + draw)
    second.write_text('name = "second"\nkind = "nash_averaging"\nepisodes = 100\nseeds = 2\nreuse = ["first"]\n'
                      '[policies]\nbot = "bot"\n' + draw)
    planned: dict = {}
    assert planned_experiment(str(first), load_experiment, planned)[1] == 6 * 100 * 2  # 4 drawn: 6 pairs
    # 5 policies: 10 pairs, 6 of them the first's (the same draw), so the 4 with the Bot are left
    assert planned_experiment(str(second), load_experiment, planned)[1] == 4 * 100 * 2
    assert planned_experiment(str(second), load_experiment)[1] == 10 * 100 * 2  # alone, it plays them all
    other = tmp_path / "other.toml"  # another episode count is not the same games
    other.write_text(second.read_text().replace("episodes = 100", "episodes = 50").replace('"second"', '"other"'))
    assert planned_experiment(str(other), load_experiment, planned)[1] == 10 * 50 * 2


def test_an_experiment_that_reuses_a_league_runs_finish_is_planned_without_its_games(tmp_path, monkeypatch):
    import os
    from pathlib import Path

    from league.studies.reproduce import Plan, describe

    monkeypatch.chdir(Path(__file__).resolve().parents[3])
    art = tmp_path / "art"  # the league step's artifacts; the preset names one side's file relative to here
    preset = tmp_path / "row.toml"
    preset.write_text(f'name = "row"\nkind = "head_to_head"\ngames = 128\nsubject = '
                      f'"{os.path.relpath(art)}/populations/stage3/population.json"\nsubject_label = "s3"\n'
                      f'reuse = ["stage3-stage3-vs-stage2"]\n'
                      f'[opponents]\nstage2 = "{art}/populations/stage2/population.json"\n')

    def planned() -> int:
        steps = [Step(kind="league", preset="presets/stage3.toml", artifacts=str(art)),
                 Step(kind="experiment", preset=str(preset))]
        [_, row] = describe(Plan(db=f"sqlite:///{tmp_path}/league.db", snapshot=None, steps=steps), None)
        assert row["name"] == "row"
        return row["work"]

    assert planned() == 0  # the run's finish plays its Stage III against its Stage II so
    preset.write_text(preset.read_text().replace("games = 128", "games = 64"))  # not the games it plays
    assert planned() == 500 * 3
