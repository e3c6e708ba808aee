"""What `hcsp` tells a newcomer: its version, every command's help, and tables that keep names apart."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from league.cli import main
from league.running.config import load_config
from league.store.db import open_database, write_session
from league.store.registry import add_member, create_population, create_run, register_policy
from sim.errors import UserError
from sim.tasks import TASKS

HCSP = str(Path(sys.executable).with_name("hcsp"))


def hcsp(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([HCSP, *argv], capture_output=True, text=True, timeout=120)


def test_version_comes_from_the_package_metadata():
    done = hcsp("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"hcsp {version('hcsp')}"


def test_eval_skill_help_lists_the_skills_and_explains_every_option():
    done = hcsp("eval", "skill", "--help")
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    assert all(name in text for name in TASKS), text
    for option, words in (("--checkpoint PATH", "the checkpoint to evaluate"), ("--episodes EPISODES", "episodes to"),
                          ("--seed SEED", "seed of"), ("--json", "print one JSON object")):
        assert f"{option} {words}" in text, option


def test_an_unknown_skill_is_refused_with_the_known_names():
    done = hcsp("eval", "skill", "volley", "--checkpoint", "x.pt")
    assert done.returncode == 2
    assert "invalid choice: 'volley'" in done.stderr and "'pass_hover'" in done.stderr


def test_percent_signs_print_once_in_a_description_and_in_the_listing():
    own = hcsp("eval", "matchup", "--help").stdout
    listing = hcsp("eval", "--help").stdout
    assert "95% intervals" in own and "%%" not in own
    assert "95%" in listing and "%%" not in listing


def test_league_run_help_says_the_artifacts_folder_holds_replays_too():
    text = " ".join(hcsp("league", "run", "--help").stdout.split())
    assert "--artifacts DIR the run's output folder: checkpoints, MCAP replays and TensorBoard logs" in text


def test_league_show_prints_long_names_in_full(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'league.db'}"
    engine = open_database(url)
    names = ["psro-nash-best-response-generation-1", "psro-nash-best-response-generation-2"]
    with write_session(engine) as session:
        run = create_run(session, "names")
        population = create_population(session, run.id, "long", "psro_nash")
        for name in names:
            add_member(session, population.id, register_policy(session, run.id, name, "high_level", stage=2).id)
    engine.dispose()
    assert main(["league", "show", "--db", url]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if "generation-" in line]
    assert [name for name in names if any(name in row for row in rows)] == names
    assert len({row.index("high_level") for row in rows}) == 1  # the columns still line up
    assert len(rows) == 4  # the matrix twice: draws as half, then decisive


def test_train_ppo_rollout_steps_in_a_league_config_points_to_train_rollout_steps(tmp_path):
    path = tmp_path / "league.toml"
    path.write_text('[run]\nname = "x"\n[train]\nrollout_steps = 16\n[train.ppo]\nrollout_steps = 32\n')
    with pytest.raises(UserError, match=r"train\.ppo\.rollout_steps = 32 is not read by the league.*"
                                        r"set train\.rollout_steps.*\(now 16\)"):
        load_config(path)
    path.write_text('[run]\nname = "x"\n[train]\nrollout_steps = 16\n')
    assert load_config(path).train.rollout_steps == 16


def _readme_section(title: str) -> str:
    text = (Path(__file__).resolve().parents[3] / "README.md").read_text()
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end]


def test_the_readme_says_how_to_reach_hcsp_and_its_commands_parse():
    from league.cli import build_parser

    section = _readme_section("Using hcsp")
    assert "source .venv/bin/activate" in section and ".venv/bin/hcsp" in section
    makefile = (Path(__file__).resolve().parents[3] / "Makefile").read_text()
    for target in ("install", "run", "test", "bench"):
        assert f"`make {target}`" in section and f"\n{target}:" in makefile, target
    commands = [line.split("#")[0].split() for line in section.splitlines() if line.startswith("hcsp ")]
    assert len(commands) >= 6
    parser = build_parser()
    for argv in commands:
        assert parser.parse_args(argv[1:]).func is not None, argv


def test_make_runs_league_run_gets_past_its_database_check_in_a_fresh_checkout(tmp_path, monkeypatch):
    """`make run`'s command, from a folder holding no runs/ yet (a fresh clone): the database it
    names can be created, and the README's next commands (`hcsp league show`, no --db) read it."""
    from league.cli import build_parser
    from league.store.db import open_database

    makefile = (Path(__file__).resolve().parents[3] / "Makefile").read_text()
    recipe = makefile[makefile.index("\nrun:"):].split("\n\n")[0]
    (line,) = [x for x in recipe.splitlines() if "hcsp league run" in x]
    args = build_parser().parse_args(line.split("hcsp", 1)[1].split())
    monkeypatch.chdir(tmp_path)
    open_database(args.db).dispose()  # what league run does before Ray starts
    show = build_parser().parse_args(["league", "show"])
    open_database(show.db, create=False).dispose()  # the next command finds it


def test_the_readme_says_what_make_test_skips_and_how_to_enable_it():
    section = _readme_section("What `make test` runs")
    for words in ("HCSP_TEST_POSTGRES_URL", "127.0.0.1:5432", "HCSP_CHROMIUM", "HCSP_REQUIRE_BROWSER", "skipped"):
        assert words in section, words
