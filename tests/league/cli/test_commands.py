"""The league's CLI commands, run through `hcsp`'s own parser."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import sqlalchemy as sa

from league.cli import main
from league.store.db import ENV_URL, open_database, write_session
from league.store.registry import add_member, create_population, record_meta_strategy
from league.store.results import Side, record_result
from tests.league.seed import seed_policies

HCSP = str(Path(sys.executable).with_name("hcsp"))


def run_json(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_solve_prints_distribution_value_and_exploitability(tmp_path, capsys):
    path = tmp_path / "rps.json"
    path.write_text(json.dumps([[0, -1, 1], [1, 0, -1], [-1, 1, 0]]))
    report = run_json(capsys, ["league", "solve", str(path), "--solver", "psro_nash", "--json"])
    assert report["distribution"] == pytest.approx([1 / 3] * 3)
    assert report["game_value"] == pytest.approx(0, abs=1e-12)
    assert report["exploitability"] == pytest.approx(0, abs=1e-12)


def test_solve_accepts_win_rates(tmp_path, capsys):
    path = tmp_path / "w.json"
    path.write_text(json.dumps([[0.5, 0.7], [0.3, 0.5]]))
    report = run_json(capsys, ["league", "solve", str(path), "--win-rates", "--json"])
    assert report["distribution"] == pytest.approx([1, 0])


@pytest.mark.parametrize(
    ("matrix", "extra", "message"),
    [
        ([[0, 1], [1, 0]], [], "not antisymmetric: [0][1] = 1.0 but [1][0] = 1.0"),
        ([[0, 1]], [], "square and non-empty"),
        ([[0, 1], [-1, 0]], ["--solver", "alpha"], "unknown solver 'alpha'"),
        ([[0.5, 1.5], [-0.5, 0.5]], ["--win-rates"], "win rate [0][1] = 1.5"),
    ],
)
def test_solve_bad_input_is_one_clear_line(tmp_path, capsys, matrix, extra, message):
    path = tmp_path / "m.json"
    path.write_text(json.dumps(matrix))
    assert main(["league", "solve", str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_show_lists_populations_members_matrix_and_meta_strategy(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'league.db'}"
    engine = open_database(url)
    run_id, (a, b) = seed_policies(engine, 2)
    with write_session(engine) as session:
        population = create_population(session, run_id, "stage2", "psro_nash")
        add_member(session, population.id, a)
        add_member(session, population.id, b)
        record_meta_strategy(session, population.id, 0, "psro_nash", [0.0, 1.0])
    record_result(engine, Side(a), Side(b), seed=0, wins=1, draws=2, losses=7, key="k")
    engine.dispose()
    report = run_json(capsys, ["league", "show", "--db", url, "--json"])
    assert report["run"]["id"] == run_id
    (shown,) = report["populations"]
    assert [m["id"] for m in shown["members"]] == [a, b]
    assert shown["win_rates"] == [[0.5, 0.2], [0.8, 0.5]]
    assert shown["meta_strategy"]["weights"] == [0.0, 1.0]
    assert main(["league", "show", "--db", url]) == 0
    table = capsys.readouterr().out
    assert "stage2" in table and "0.200" in table and "1.000" in table


def test_show_unknown_run_and_bad_url_are_clear_errors(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'league.db'}"
    open_database(url).dispose()
    assert main(["league", "show", "--db", url, "--run", "42"]) == 2
    assert "unknown run id 42" in capsys.readouterr().err
    assert main(["league", "show", "--db", "postgres://:::"]) == 2
    assert "database URL" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["league", "show"], ["league", "export", "flat", "--out", "out"],
                                  ["eval", "matchup", "1", "bot", "--episodes", "1", "--seeds", "1"]])
def test_a_read_in_a_fresh_folder_says_the_database_is_missing_and_creates_nothing(tmp_path, argv):
    env = {k: v for k, v in os.environ.items() if k != ENV_URL}
    done = subprocess.run([HCSP, *argv], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "database 'runs/league.db' does not exist" in done.stderr
    assert str(tmp_path / "runs" / "league.db") in done.stderr and "hcsp league run" in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_read_of_a_database_without_tables_says_so_and_adds_none(tmp_path, capsys):
    path = tmp_path / "empty.db"
    path.touch()
    assert main(["league", "show", "--db", f"sqlite:///{path}"]) == 2
    err = capsys.readouterr().err
    assert "holds no league" in err and "hcsp league run" in err
    with sqlite3.connect(path) as conn:
        assert conn.execute("SELECT name FROM sqlite_master").fetchall() == []


def test_a_read_of_an_empty_postgres_schema_says_so_and_adds_no_tables(postgres_url, capsys):
    assert main(["league", "show", "--db", postgres_url]) == 2
    assert "holds no league" in capsys.readouterr().err
    engine = sa.create_engine(postgres_url)
    with engine.connect() as conn:
        assert sa.inspect(conn).get_table_names() == []
    engine.dispose()


def test_bench_solvers_reports_times_and_exploitability_per_size(capsys):
    report = run_json(capsys, ["bench", "solvers", "--json", "--sizes", "5,20", "--repeats", "2"])
    assert [row["n"] for row in report["results"]] == [5, 20]
    for row in report["results"]:
        for name in ("psro_nash", "maxent_nash"):
            assert row[name]["seconds"] > 0 and row[name]["max_exploitability"] < 1e-9


def test_export_writes_the_population_and_the_learning_curve_of_the_members_its_run_trained(tmp_path, capsys):
    from league.store import jobs
    from league.store.db import open_database, write_session
    from league.store.registry import add_member, create_population, create_run, register_policy
    from workers import flat
    from workers.checkpoint import file_sha256
    from workers.config import PPOConfig

    url = f"sqlite:///{tmp_path / 'league.db'}"
    engine = open_database(url)
    ppo = PPOConfig(hidden=[16, 16])
    path, _ = flat.save(flat.state_of(flat.new_policy(1, ppo), ppo), tmp_path / "ckpt", {"seed": 1})
    with write_session(engine) as s:
        run = create_run(s, "curves")
        population = create_population(s, run.id, "sp", "sp")
        policy = register_policy(s, run.id, "sp-0", "flat", stage=2, checkpoint_path=str(path),
                                 checkpoint_sha256=file_sha256(path), meta={"env_steps": 12800})
        add_member(s, population.id, policy.id)
        job_id = jobs.enqueue(s, "train_flat", {"generation": 0}, run_id=run.id).id
    assert jobs.claim(engine, "w").id == job_id
    jobs.finish(engine, job_id, "w", {"env_steps": 12800, "curve": [[6400, 0.4], [12800, 0.55]]})
    engine.dispose()
    assert main(["league", "export", "sp", "--run", "curves", "--db", url, "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "learning_curves.png" in out
    assert (tmp_path / "out" / "population.json").is_file()
    assert (tmp_path / "out" / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_league_show_and_export_leave_the_database_file_as_it_is(tmp_path, capsys):
    """A shipped database is one rollback-journal file that git tracks: reading it must not switch
    it to WAL, migrate it or touch it."""
    import hashlib
    import sqlite3

    from league.store.db import open_database, write_session
    from league.store.registry import add_member, create_population, create_run, register_policy

    db = tmp_path / "shipped.db"
    engine = open_database(f"sqlite:///{db}")
    with write_session(engine) as s:
        run = create_run(s, "shipped")
        population = create_population(s, run.id, "bots", "fsp")
        add_member(s, population.id, register_policy(s, run.id, "bot", "high_level", meta={"builtin": "bot"}).id)
    engine.dispose()
    with sqlite3.connect(db) as connection:  # as a snapshot ships: one file, no WAL
        connection.execute("PRAGMA journal_mode=DELETE")
    before, mtime = hashlib.sha256(db.read_bytes()).hexdigest(), db.stat().st_mtime_ns
    assert main(["league", "show", "--db", f"sqlite:///{db}"]) == 0
    assert main(["league", "export", "bots", "--db", f"sqlite:///{db}", "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before and db.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("shipped")) == ["shipped.db"]


def test_bench_exploiters_measures_each_kinds_loop_alone_and_side_by_side(capsys):
    """A tiny budget: each kind's loop runs alone and two side by side, its window of updates counted
    from its own progress records (games x rollout steps each), and the ratio is against the bound
    from the loop's own core time."""
    report = run_json(capsys, ["bench", "exploiters", "--json", "--games", "4", "--rollout-steps", "10",
                               "--updates", "2", "--warmup", "1", "--processes", "2"])
    assert list(report["kinds"]) == ["shipped", "own", "refine"] and report["target_ratio"] == 0.85
    for row in report["kinds"].values():
        assert row["processes"] == 2 and len(row["per_process_steps_per_s"]) == 2
        assert 0 < row["alone_cores_used"] <= 1.5  # one MuJoCo thread and one torch thread
        expected = row["cores"] * row["alone_steps_per_s"] / row["alone_cores_used"]  # cores over core time per step
        assert row["bound_steps_per_s"] == pytest.approx(expected, rel=0.02)
        assert row["side_by_side_to_bound"] == pytest.approx(row["side_by_side_steps_per_s"] / row["bound_steps_per_s"],
                                                             rel=0.01)
    assert report["targets_met"] == all(r["side_by_side_to_bound"] >= 0.85 for r in report["kinds"].values())
