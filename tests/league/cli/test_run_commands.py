"""`hcsp league run` config errors (before Ray starts) and `hcsp eval matchup` (no Ray)."""

from __future__ import annotations

import json

import pytest

from league.cli import main
from league.running.config import load_config
from league.store.db import open_database, write_session
from league.store.registry import add_member, create_population, create_run, record_meta_strategy, register_policy
from sim.errors import UserError
from workers import flat
from workers.config import PPOConfig

SMALL = PPOConfig(hidden=[32, 32])


def write(tmp_path, text: str):
    path = tmp_path / "league.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "message"), [
    ('[run]\nname = "x"\n[train]\nbogus = 1\n', "train.bogus: unknown key"),
    ('[run]\nname = "x"\nspeed = 2\n', "speed: unknown key"),
    ('[run]\nname = "x"\n[population]\nsolver = "best"\n', "unknown solver 'best'"),
    ('[run]\nname = "x"\n[workers]\nrollout_workers = 0\n', "workers.rollout_workers: Input should be greater"),
    ('[workers]\nrollout_workers = 1\n', "run: Field required"),
    ('[run]\nname = "x"\n[evaluation]\nepisodes = 10\nseeds = 1\nbudget_episodes = 20\n',
     "evaluation.budget_episodes 20 is below the 30 episodes"),
    ('[run\nname = "x"\n', "not valid TOML"),
    ('[run]\nname = "x"\n[train.ppo]\nactor_lr = inf\n', "train.ppo.actor_lr: Input should be a finite number"),
    ('[run]\nname = "x"\n[train.ppo]\naction_offset = nan\n', "train.ppo.action_offset: Input should be a finite"),
    ('[run]\nname = "x"\n[database]\nbusy_timeout_s = inf\n', "database.busy_timeout_s: Input should be a finite"),
    ('[run]\nname = "x"\n[train.ppo]\nhidden = [-4]\n', "train.ppo.hidden.0: Input should be greater than or equal"),
    ('[run]\nname = "x"\n[train.ppo]\nhidden = [1e8, 1e8]\n', "train.ppo.hidden.0: Input should be less than or equal"),
    ('[run]\nname = "x"\n[train.ppo]\nhidden = []\n', "train.ppo.hidden: List should have at least 1 item"),
    ('[run]\nname = "x"\nseed = -1\n', "run.seed: Input should be greater than or equal to 0"),
    ('[run]\nname = "x"\n[workers]\ngames_per_worker = 9223372036854775808\n', "workers.games_per_worker: "),
    (f'[run]\nname = "{"n" * 201}"\n', "run.name: String should have at most"),
    ('[run]\nname = "../outside"\n', "run.name: String should match pattern"),  # runs/<name>/ stays in runs/
    ('[run]\nname = "a/b"\n', "run.name: String should match pattern"),
    ('[run]\nname = ".hidden"\n', "run.name: String should match pattern"),
    (f'[run]\nname = "x"\n[population]\nname = "{"p" * 200}"\n', "population.name: String should have at most"),
])
def test_a_bad_config_is_an_error_naming_the_key_before_anything_starts(tmp_path, capsys, text, message):
    path = write(tmp_path, text)
    assert main(["league", "run", str(path), "--db", f"sqlite:///{tmp_path / 'db.sqlite'}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hcsp: error: ") and message in err and str(path) in err
    assert not (tmp_path / "db.sqlite").exists()  # nothing was started, not even the database


def test_a_huge_unknown_key_or_value_is_named_in_a_short_message(tmp_path, capsys):
    huge = "k" * 10_000_000
    for text in (f'[run]\nname = "x"\n{huge} = 1\n', f'[run]\nname = "x"\n[population]\nsolver = "{huge}"\n'):
        path = write(tmp_path, text)
        assert main(["league", "run", str(path), "--db", f"sqlite:///{tmp_path / 'db.sqlite'}"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("hcsp: error: ") and "kkkk" in err and len(err) < 600, err[:1000]


@pytest.mark.parametrize("db", ["missing folder", "not a database"])
def test_a_database_that_cannot_be_opened_is_an_error_before_ray_starts(tmp_path, db):
    """In its own process (this one may hold the tests' shared Ray): one line, and no Ray started."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "missing" / "dir" / "league.db"
    if db == "not a database":
        path = tmp_path / "notes.db"
        path.write_text("not a database\n" * 100)
    config = write(tmp_path, '[run]\nname = "x"\n')
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    out = subprocess.run([str(Path(sys.executable).parent / "hcsp"), "league", "run", str(config), "--db",
                          f"sqlite:///{path}"], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr[-2000:]
    err = out.stderr
    assert err.startswith("hcsp: error: ") and err.count("\n") == 1 and str(path.parent) in err, err
    assert "Ray" not in err and "ray" not in out.stdout  # no Ray was started (it logs when it starts)
    assert not (tmp_path / "missing").exists()


def test_the_longest_names_a_config_takes_fit_every_column_made_from_them(tmp_path):
    """A run or population name as long as the config allows still fits the database columns it
    becomes part of (the run, its Coordinator's job owner name, its policies' names); one more
    character is refused by name."""
    from league.running.config import POPULATION_NAME_MAX, RUN_NAME_MAX
    from league.running.coordinator import coordinator_name
    from league.store.models import Job, Policy, Population, Run

    def parsed(run: int, population: int):
        return load_config(write(tmp_path, f'[run]\nname = "{"r" * run}"\n[population]\nname = "{"p" * population}"\n'))

    config = parsed(RUN_NAME_MAX, POPULATION_NAME_MAX)
    run, population = config.run.name, config.population.name
    assert len(run) <= Run.__table__.c.name.type.length
    assert len(coordinator_name(run)) <= Job.__table__.c.worker.type.length
    assert len(population) <= Population.__table__.c.name.type.length
    assert len(f"{population}-{2**63}-job{2**63}") <= Policy.__table__.c.name.type.length
    with pytest.raises(UserError, match="run.name: String should have at most"):
        parsed(RUN_NAME_MAX + 1, 1)
    with pytest.raises(UserError, match="population.name: String should have at most"):
        parsed(1, POPULATION_NAME_MAX + 1)


def test_the_smoke_preset_is_valid_and_small():
    config = load_config("presets/smoke.toml")
    assert config.population.size == 3 and config.evaluation.nash_average
    assert config.workers.rollout_workers * config.workers.cpus_per_worker <= 2


def checkpoint(tmp_path, seed: int) -> tuple[str, str]:
    path, sha = flat.save(flat.state_of(flat.new_policy(seed, SMALL), SMALL), tmp_path)
    return str(path), sha


def matchup(capsys, *argv: str) -> dict:
    assert main(["eval", "matchup", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_eval_matchup_between_checkpoints_reports_both_sides_per_seed_and_averaged(tmp_path, capsys):
    a, _ = checkpoint(tmp_path, 1)
    b, _ = checkpoint(tmp_path, 2)
    report = matchup(capsys, a, b, "--episodes", "8", "--seeds", "2", "--games", "4")
    assert [row["seed"] for row in report["seeds"]] == [0, 1]
    for row in report["seeds"]:
        sa, sb = row["a"], row["b"]
        assert sa["wins"] + sa["draws"] + sa["losses"] == 8
        assert (sa["wins"], sa["draws"], sa["losses"]) == (sb["losses"], sb["draws"], sb["wins"])
        assert sa["ci95"][0] <= sa["win_rate"] <= sa["ci95"][1]
        assert sa["win_rate"] + sb["win_rate"] == pytest.approx(1.0)
        assert sum(v for k, v in row["by_schedule"].items() if k.startswith("seat0_serve")) == 2
    total = report["average"]["a"]
    assert total["wins"] == sum(row["a"]["wins"] for row in report["seeds"])
    assert sum(report["fault_counts"].values()) == 16
    assert report["average"]["a_win_rate_mean"] == pytest.approx(
        sum(row["a"]["win_rate"] for row in report["seeds"]) / 2)


def test_eval_matchup_takes_policy_ids_and_population_names(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'league.db'}"
    engine = open_database(url)
    paths = [checkpoint(tmp_path, seed) for seed in (1, 2)]
    with write_session(engine) as s:
        run = create_run(s, "r")
        ids = [register_policy(s, run.id, f"p{k}", "flat", checkpoint_path=p, checkpoint_sha256=h).id
               for k, (p, h) in enumerate(paths)]
        population = create_population(s, run.id, "league-pop", "psro_nash")
        for pid in ids:
            add_member(s, population.id, pid)
        record_meta_strategy(s, population.id, 2, "psro_nash", [0.0, 1.0])
    engine.dispose()
    by_id = matchup(capsys, str(ids[0]), str(ids[1]), "--db", url, "--episodes", "4", "--seeds", "1", "--games", "2")
    assert by_id["a"] == "policy 1 (p0)" and by_id["seeds"][0]["b_picks"] == [4]
    by_population = matchup(capsys, str(ids[0]), "league-pop", "--db", url, "--episodes", "4", "--seeds", "1",
                            "--games", "2")
    assert by_population["b"].startswith("population league-pop")
    # the population's meta-strategy puts all weight on its second member
    assert by_population["seeds"][0]["b_picks"] == [0, 4]


@pytest.mark.parametrize(("ref", "message"), [
    ("12345", "unknown policy id 12345"),
    ("nobody", "'nobody' is not a side: a side is a policy id, a population name, a population.json file"),
])
def test_eval_matchup_names_a_side_it_cannot_find(tmp_path, capsys, ref, message):
    a, _ = checkpoint(tmp_path, 1)
    url = f"sqlite:///{tmp_path / 'league.db'}"
    open_database(url).dispose()  # a league with no such side (a missing database is its own error)
    assert main(["eval", "matchup", a, ref, "--db", url]) == 2
    assert message in capsys.readouterr().err
