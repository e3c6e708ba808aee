"""Experiments (league.studies.experiments) and the results report (league.studies.report) on real games, a real
database and real population files: every matchup seed recorded once, a killed experiment
resumed to the same counts, Nash averaging stored, and the report written from the database."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from api.app import create_app
from league.cli import main
from league.store.db import open_database, read_session
from league.store.models import Job, MatchResult, NashEvaluation, Report
from league.studies.experiment_config import JOB_KIND, parse_experiment
from league.studies.experiment_summary import summary
from league.studies.experiments import run_experiment
from league.studies.report import sides_series, write_report
from sim.errors import UserError
from tests.api.conftest import TestClient
from workers import flat
from workers.checkpoint import file_sha256
from workers.config import PPOConfig

EPISODES = 4


def flat_population(folder: Path, name: str, seeds: list[int], weights: list[float]) -> Path:
    """A population.json of untrained flat policies (they fault fast: short points)."""
    folder.mkdir(parents=True, exist_ok=True)
    ppo = PPOConfig(hidden=[16, 16])
    members = []
    for k, (seed, weight) in enumerate(zip(seeds, weights, strict=True)):
        path, sha = flat.save(flat.state_of(flat.new_policy(seed, ppo), ppo), folder, {"seed": seed})
        target = folder / f"{sha}.pt"
        path.rename(target)
        members.append({"name": f"{name}-{k}", "kind": "flat", "stage": 0, "weight": weight, "steps": 1000 * (k + 1),
                        "wall_time_s": 1.5, "checkpoint": target.name, "sha256": file_sha256(target)})
    document = {"format": 1, "run": f"{name}-run", "population": name, "solver": "psro_nash", "members": members,
                "skill_pool": []}
    (folder / "population.json").write_text(json.dumps(document))
    return folder / "population.json"


@pytest.fixture
def files(tmp_path) -> dict[str, Path]:
    return {"a": flat_population(tmp_path / "a", "alpha", [1, 2], [0.25, 0.75]),
            "b": flat_population(tmp_path / "b", "beta", [3], [1.0])}


@pytest.fixture
def engine(tmp_path):
    engine = open_database(f"sqlite:///{tmp_path / 'results.db'}")
    yield engine
    engine.dispose()


def head_to_head(files, **overrides):
    return parse_experiment({"name": "h2h", "kind": "head_to_head", "episodes": EPISODES, "seeds": 2, "games": 4,
                             "subject": str(files["a"]), "subject_label": "alpha",
                             "opponents": {"beta": str(files["b"]), "bot": "bot"},
                             "paper": {"bot": "71%", "average": "82.9%"}, **overrides}, "test")


def test_a_head_to_head_records_every_matchup_seed_once_and_resumes_after_a_kill(engine, files):
    config = head_to_head(files)

    class Killed(Exception):
        pass

    def die_after_two(result):
        if result["done"] == 2:
            raise Killed

    with pytest.raises(Killed):
        run_experiment(config, engine, die_after_two)
    with read_session(engine) as s:
        assert s.scalar(sa.select(sa.func.count()).select_from(MatchResult)) == 2
    report = run_experiment(config, engine)
    assert report["complete"] and report["status"] == "done"
    with read_session(engine) as s:
        results = list(s.scalars(sa.select(MatchResult)))
        jobs = list(s.scalars(sa.select(Job).where(Job.kind == JOB_KIND)))
    assert len(results) == len(jobs) == 4 and all(j.state == "done" for j in jobs)
    assert all(r.wins + r.draws + r.losses == EPISODES for r in results)
    assert len({r.idempotency_key for r in results}) == 4
    beta, bot = report["matchups"]
    assert (beta["b"], bot["b"]) == ("beta", "bot") and beta["episodes"] == bot["episodes"] == 2 * EPISODES
    assert beta["wins"] + beta["draws"] + beta["losses"] == 2 * EPISODES
    assert 0.0 <= beta["win_rate"] <= 1.0 and beta["ci95"][0] <= beta["win_rate"] <= beta["ci95"][1]
    decisive = beta["wins"] + beta["losses"]
    assert beta["decisive_rate"] == (beta["wins"] / decisive if decisive else 0.5)
    assert sum(sum(c.values()) for c in bot["point_ends"].values()) == bot["episodes"]  # every point, by how it ended
    # a mixture side is recorded as its population with the file's weights
    assert {tuple(r.side_a_weights) for r in results} == {(0.25, 0.75)}
    # a third run plays nothing more
    again = run_experiment(config, engine, lambda r: pytest.fail(f"played {r} again"))
    assert again["matchups"] == report["matchups"]


def test_a_sides_budget_is_all_the_training_its_population_file_states(engine, files):
    document = json.loads(files["b"].read_text())
    files["b"].write_text(json.dumps({**document, "training": {"env_steps": 99_999, "parts": {"beta": 1000,
                                                                                              "stage2": 98_999}}}))
    report = run_experiment(head_to_head(files, seeds=1), engine)
    sides = {x["label"]: x for x in report["sides"]}
    assert (sides["beta"]["training_steps"], sides["beta"]["env_steps"]) == (99_999, 1000)
    assert sides["alpha"]["training_steps"] == sides["alpha"]["env_steps"] == 3000  # no figure: its members' own
    assert sides["bot"]["training_steps"] == 0


def test_an_ablations_report_draws_the_curves_of_the_runs_that_made_its_sides(engine, files, tmp_path):
    from league.store import jobs
    from league.store.db import write_session
    from league.store.registry import create_run

    with write_session(engine) as s:  # the run that trained alpha's members, as the league records it
        run = create_run(s, "alpha-run")
        job_id = jobs.enqueue(s, "train_flat", {"generation": 0}, run_id=run.id).id
    jobs.claim(engine, "trainer", ["train_flat"])
    jobs.finish(engine, job_id, "trainer", {"env_steps": 200, "curve": [[100, 0.5], [200, None], [300, 0.7]]})
    run_experiment(head_to_head(files, seeds=1, table="ablations"), engine)
    written = write_report(engine, ["h2h"], tmp_path / "results.md")
    [png] = [f for f in written.files if f.name == "results-h2h-curves.png"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "![h2h learning curves](results-h2h-curves.png)" in written.path.read_text()
    # a training both sides' runs hold (a Stage III run's own Stage II export) is drawn once, the subject's
    both = [{"label": "alpha", "source_runs": ["alpha-run"]}, {"label": "beta", "source_runs": ["alpha-run"]}]
    assert list(sides_series(engine, both)) == [f"alpha: train_flat (job {job_id})"]
    assert sides_series(engine, both)[f"alpha: train_flat (job {job_id})"] == [(100, 0.5), (300, 0.7)]


def test_the_average_is_over_the_opponents_the_paper_averages_and_changes_without_replaying(engine, files, tmp_path):
    opponents = {"beta": str(files["b"]), "bot": "bot", "random": "random"}
    report = run_experiment(head_to_head(files, seeds=1, opponents=opponents), engine)
    rates = {m["b"]: m["win_rate"] for m in report["matchups"]}

    def average_line(path) -> str:
        [line] = [x for x in path.read_text().splitlines() if x.startswith("| average of")]
        return line

    written = write_report(engine, ["h2h"], tmp_path / "all.md")
    assert average_line(written.path).startswith(f"| average of 3 | | {100 * sum(rates.values()) / 3:.1f}%")
    # only what the report shows changed: nothing is played again
    config = head_to_head(files, seeds=1, opponents=opponents, average_of=["beta", "random"],
                          shown={"alpha": "first_alpha", "beta": "old_beta"})
    run_experiment(config, engine, lambda r: pytest.fail(f"played {r} again"))
    written = write_report(engine, ["h2h"], tmp_path / "two.md")
    assert average_line(written.path).startswith(f"| average of 2 | | {50 * (rates['beta'] + rates['random']):.1f}%")
    # a side the report names otherwise (its files renamed after the games) keeps its label in the database
    text = written.path.read_text()
    assert "first_alpha's average against 2 opponents" in text and "| first_alpha against old_beta (h2h) |" in text
    assert "alpha against" not in text.replace("first_alpha against", "")


def test_the_same_name_with_another_configuration_is_refused(engine, files):
    run_experiment(head_to_head(files, seeds=1, opponents={"beta": str(files["b"])}), engine)
    with pytest.raises(UserError, match="already has a run named 'h2h' with another configuration"):
        run_experiment(head_to_head(files, seeds=1, opponents={"beta": str(files["b"])}, episodes=8), engine)


@pytest.mark.parametrize("change, message", [
    ({"opponents": {}}, "needs a subject and at least one opponent"),
    ({"subject_label": "beta"}, "is also an opponent's label"),
    ({"policies": {"x": "bot"}}, "belong to a nash_averaging experiment"),
    ({"episodes": 2}, "episodes"),
    ({"kind": "league"}, "kind"),
    ({"of": ["a", "b"]}, "of and opponent belong to an over_runs experiment"),
    ({"average_of": ["beta", "nobody"]}, "average_of names 'nobody', no opponent; opponents are beta, bot"),
    ({"shown": {"gamma": "g"}}, "shown names 'gamma', no side; sides are alpha, beta, bot"),
])
def test_a_bad_experiment_is_refused_naming_the_key(files, change, message):
    with pytest.raises(UserError, match=message):
        head_to_head(files, **change)


def test_independent_runs_head_to_heads_are_taken_together_once_each_is_finished(engine, files, tmp_path, capsys):
    runs = [head_to_head(files, name=f"run{k}-h2h", seed=10 * k, seeds=1, opponents={"beta": str(files["b"])})
            for k in (1, 2)]
    together = {"name": "over", "kind": "over_runs", "of": ["run1-h2h", "run2-h2h"], "opponent": "beta",
                "subject_label": "alpha", "paper": {"beta": "71.5 +- 8.0%"}, "conclusions": {"beta": "As the paper."}}
    run_experiment(runs[0], engine)
    with pytest.raises(UserError, match="'run2-h2h' is no experiment in this database; run each first"):
        run_experiment(parse_experiment(together, "test"), engine)
    played = [run_experiment(c, engine)["matchups"][0] for c in runs]
    wrong = parse_experiment({**together, "name": "wrong", "opponent": "bot"}, "test")
    with pytest.raises(UserError, match="'run1-h2h' has no matchup against 'bot'"):
        run_experiment(wrong, engine)
    wrong = parse_experiment({**together, "name": "wrong", "subject_label": "gamma"}, "test")
    with pytest.raises(UserError, match="'run1-h2h' plays 'alpha', not subject_label 'gamma'"):
        run_experiment(wrong, engine)
    # it played nothing: another list of runs under the same name replaces the stored one
    reversed_ = run_experiment(parse_experiment({**together, "of": ["run2-h2h", "run1-h2h"]}, "test"), engine)
    assert [p["experiment"] for p in reversed_["over_runs"]["parts"]] == ["run2-h2h", "run1-h2h"]
    report = run_experiment(parse_experiment(together, "test"), engine, lambda r: pytest.fail(f"played {r}"))
    r = report["over_runs"]
    assert report["complete"] and report["status"] == "done" and r["runs"] == 2
    rates = [m["win_rate"] for m in played]
    assert [p["win_rate"] for p in r["parts"]] == rates
    assert [p["wins"] for p in r["parts"]] == [m["wins"] for m in played]
    assert r["mean"] == pytest.approx(np.mean(rates)) and r["spread"] == pytest.approx(np.std(rates, ddof=1))
    assert r["decisive_mean"] == pytest.approx(np.mean([m["decisive_rate"] for m in played]))
    # the report's headline row is the mean and spread, beside the paper's figure, with the conclusion
    written = write_report(engine, ["over"], tmp_path / "results.md")
    [row] = written.headline
    assert row["ours"] == f"{100 * r['mean']:.1f}% ± {100 * r['spread']:.1f}" and row["paper"] == "71.5 +- 8.0%"
    assert row["what"] == "alpha against its own beta, over 2 independent runs (over)" and row["table"] == "headline"
    assert row["conclusion"] == "As the paper." and row["budget"] == "3,000 / 1,000"
    text = written.path.read_text()
    assert "## Over independent runs: over" in text and "| run2-h2h | alpha against beta |" in text
    preset = tmp_path / "over.toml"
    preset.write_text('name = "over"\nkind = "over_runs"\nof = ["run1-h2h", "run2-h2h"]\nopponent = "beta"\n'
                      'subject_label = "alpha"\npaper = { beta = "71.5 +- 8.0%" }\n'
                      'conclusions = { beta = "As the paper." }\n')
    assert main(["eval", "experiment", str(preset), "--db", str(engine.url)]) == 0
    out = capsys.readouterr().out
    assert f"over 2 runs: {r['mean']:.3f} ± {r['spread']:.3f} draws as half" in out


@pytest.mark.parametrize("change, message", [
    ({"of": ["one"]}, "needs `of`, at least 2 different experiments"),
    ({"of": ["one", "one"]}, "at least 2 different experiments"),
    ({"opponent": None}, "and the `opponent` label of their matchup"),
    ({"subject": "bot"}, "takes subject from the experiments it names"),
])
def test_a_bad_over_runs_experiment_is_refused_naming_the_key(change, message):
    with pytest.raises(UserError, match=message):
        parse_experiment({"name": "over", "kind": "over_runs", "of": ["one", "two"], "opponent": "beta", **change},
                         "test")


def test_a_side_that_is_neither_file_checkpoint_nor_builtin_is_refused(engine, files, tmp_path):
    config = head_to_head(files, opponents={"ghost": str(tmp_path / "nothing.pt")})
    with pytest.raises(UserError, match="ghost: .* is not a side of an experiment"):
        run_experiment(config, engine)
    config = head_to_head(files, opponents={"ghost": f"{files['b']}#nobody"})
    with pytest.raises(UserError, match="has no member 'nobody'; its members: beta-0"):
        run_experiment(config, engine)


def test_nash_averaging_stores_its_evaluation_with_each_group_against_the_mixture(engine, files, capsys):
    args = ["eval", "nash-averaging", "--policies", f"a0={files['a']}#alpha-0", f"a1={files['a']}", str(files["b"]),
            "random", "--episodes", str(EPISODES), "--seeds", "1", "--games", "4", "--name", "nash",
            "--db", str(engine.url), "--json"]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    nash = report["nash"]
    assert nash["labels"] == ["a0", "a1", "b", "random"]
    assert abs(sum(nash["weights"]) - 1.0) < 1e-6 and min(nash["weights"]) >= 0.0
    # the member of the largest weight stands for a bare file (alpha-1: 0.75)
    with read_session(engine) as s:
        evaluation = s.scalars(sa.select(NashEvaluation)).one()
        assert evaluation.run_id == report["run_id"]
    payoff = np.asarray(evaluation.payoff)
    assert np.allclose(payoff, -payoff.T)
    # groups are the population files (and each built-in alone); a group's rate is its members' mean
    groups = nash["groups"]
    assert set(groups) == {"alpha", "beta", "random"} and groups["alpha"]["member_labels"] == ["a0", "a1"]
    alpha = np.mean(nash["against_mixture"][:2])
    assert groups["alpha"]["win_rate"] == pytest.approx(alpha)
    assert main(["eval", "nash-averaging", "--policies", "x=bot", "x=random", "--db", str(engine.url)]) == 2
    assert "the label 'x' is given twice" in capsys.readouterr().err


def test_scored_runs_play_the_set_without_joining_it_and_are_averaged_over_runs(engine, files, tmp_path):
    third = flat_population(tmp_path / "c", "gamma", [4, 5], [0.5, 0.5])
    config = parse_experiment({"name": "runs", "kind": "nash_averaging", "episodes": EPISODES, "seeds": 1,
                               "games": 4, "policies": {"a0": f"{files['a']}#alpha-0", "b": str(files["b"]),
                                                        "random": "random"},
                               "scored": {"run1": str(files["a"]), "run2": str(third)},
                               "runs": {"stage": ["run1", "run2"]}, "paper": {"stage": "47.6 +- 1.0%"}}, "test")
    pairs = set(itertools.combinations(["a0", "b", "random"], 2))
    assert set(config.matchups()) == pairs | {(r, p) for r in ("run1", "run2") for p in ("a0", "b", "random")}
    report = run_experiment(config, engine)
    nash = report["nash"]
    assert nash["labels"] == ["a0", "b", "random"]  # the scored sides stay out of the set
    rate = {(m["a"], m["b"]): m["win_rate"] for m in report["matchups"]}
    for run in ("run1", "run2"):  # a scored side's rate: its row against the mixture's weights
        expected = sum(w * rate[(run, p)] for w, p in zip(nash["weights"], nash["labels"], strict=True))
        assert nash["groups"][run]["win_rate"] == pytest.approx(expected)
        assert nash["groups"][run]["spread"] == 0.0
    with read_session(engine) as s:  # a bare file is its member of the largest weight (alpha-1)
        sides = {j.payload["a"] for j in s.scalars(sa.select(Job).where(Job.kind == JOB_KIND))}
    assert {"run1", "run2"} <= sides
    over = nash["runs"]["stage"]
    rates = [nash["groups"]["run1"]["win_rate"], nash["groups"]["run2"]["win_rate"]]
    assert over["runs"] == ["run1", "run2"] and over["win_rates"] == pytest.approx(rates)
    assert over["mean"] == pytest.approx(np.mean(rates)) and over["spread"] == pytest.approx(np.std(rates, ddof=1))
    written = write_report(engine, ["runs"], tmp_path / "results.md")
    text = written.path.read_text()
    assert "| stage (2 runs) | run1 " in text and "47.6 +- 1.0%" in text
    assert any(h["what"].startswith("stage against the Nash mixture of 3, over 2 runs") for h in written.headline)
    again = run_experiment(config, engine, lambda r: pytest.fail(f"played {r} again"))
    assert again["nash"]["runs"] == nash["runs"]


@pytest.mark.parametrize(("extra", "message"), [
    ({"scored": {"a0": "bot"}}, "scored 'a0' is also a policy's or a group's label"),
    ({"scored": {"s": "bot"}, "runs": {"stage": ["s", "t"]}}, r"runs.stage names \['t'\]"),
    ({"scored": {"s": "bot"}, "runs": {"stage": ["s"]}}, "it needs at least 2"),
])
def test_scored_sides_and_runs_that_do_not_fit_the_set_are_refused(files, extra, message):
    with pytest.raises(UserError, match=message):
        parse_experiment({"name": "n", "kind": "nash_averaging", "policies": {"a0": "random", "b": "bot"}, **extra},
                         "test")


def test_the_report_is_written_from_the_database_and_served_to_the_dashboard(engine, files, tmp_path):
    run_experiment(head_to_head(files, seeds=1), engine)
    nash = parse_experiment({"name": "nash", "kind": "nash_averaging", "episodes": EPISODES, "seeds": 1, "games": 4,
                             "policies": {"a": str(files["a"]), "b": str(files["b"]), "bot": "bot"},
                             "paper": {"alpha": "31.4 +- 9.3%"}}, "test")
    run_experiment(nash, engine)
    out = tmp_path / "docs" / "results.md"
    written = write_report(engine, ["h2h", "nash"], out)
    text = out.read_text()
    assert "| alpha against bot (h2h) |" in text and "| 71% |" in text and "82.9%" in text
    assert "## Nash averaging: nash" in text and "31.4 +- 9.3%" in text
    assert "4 episodes x 1 seeds per matchup, where the paper plays 500 x 3" in text
    assert [p.name for p in written.files] == ["results-nash-heatmap.png"]
    assert written.files[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    h2h = summary(engine, "h2h")["matchups"]
    bot = next(m for m in h2h if m["b"] == "bot")
    assert f"{100 * bot['win_rate']:.1f}%" in text
    with read_session(engine) as s:
        stored = s.scalars(sa.select(Report)).one()
        assert stored.markdown == text and stored.runs == ["h2h", "nash"]
    with TestClient(create_app(engine, token="")) as client:
        latest = client.get("/reports/latest").json()
    assert latest["id"] == written.report_id and latest["headline"] == written.headline
    [row] = [h for h in latest["headline"] if h["what"] == "alpha against bot (h2h)"]
    assert row["ours"].startswith(f"{100 * bot['win_rate']:.1f}% [") and row["paper"] == "71%"
    assert row["decisive"].startswith(f"{100 * bot['decisive_rate']:.1f}% [")
    assert (row["table"], row["opponent"], row["budget"]) == ("headline", "`bot`", "3,000 / 0")
    assert "the paper's column compares with the decisive one" in text
    assert f"| bot | {bot['wins']} / {bot['draws']} / {bot['losses']} | {100 * bot['win_rate']:.1f}% [" in text
    assert "How points ended" in text


def test_a_report_of_an_unknown_run_names_the_runs_there(engine, files, tmp_path):
    run_experiment(head_to_head(files, seeds=1, opponents={"beta": str(files["b"])}), engine)
    with pytest.raises(UserError, match=r"no run named 'nope' in this database \(runs: h2h\)"):
        write_report(engine, ["nope"], tmp_path / "r.md")


def test_no_report_yet_is_a_404_that_says_how_to_write_one(engine):
    with TestClient(create_app(engine, token="")) as client:
        response = client.get("/reports/latest")
    assert response.status_code == 404 and "hcsp report" in response.json()["detail"]


REPO = Path(__file__).resolve().parents[3]
PLAN = REPO / "presets" / "reproduce.toml"  # `hcsp reproduce`'s plan, not a league preset
LEAGUE_PRESETS = sorted([*(p for p in REPO.glob("presets/*.toml") if p != PLAN), *REPO.glob("presets/baselines/*.toml"),
                         *REPO.glob("presets/ablations/*.toml"), *REPO.glob("presets/independent/*.toml")])


@pytest.mark.parametrize("path", LEAGUE_PRESETS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_league_preset_loads(path):
    from league.running.config import load_config

    config = load_config(path)
    if path.parent.name == "baselines":
        t, w = config.train, config.workers
        # each baseline gets the headline HCSP policy's environment steps: Stage II 7,628,800 + Stage III 4,556,800
        assert config.population.size * t.iterations * t.rollout_steps * w.rollout_workers * w.games_per_worker \
            == 7_628_800 + 4_556_800


@pytest.mark.parametrize("path", sorted(REPO.glob("presets/experiments/*.toml")), ids=lambda p: p.name)
def test_every_experiment_preset_loads(path, monkeypatch):
    from league.studies.experiment_config import load_experiment
    from league.studies.reproduce import planned_experiment

    monkeypatch.chdir(REPO)
    # a preset that draws from populations `hcsp reproduce` has not exported yet is planned from its draw
    name, points, _ = planned_experiment(str(path), load_experiment)
    # an over_runs experiment takes the games its experiments played; every other plays some
    assert name and (points == 0 if load_experiment(path).kind == "over_runs" else points > 0)


def test_changing_only_the_papers_figures_or_notes_updates_the_stored_experiment(engine, files, tmp_path):
    first = head_to_head(files, seeds=1, opponents={"beta": str(files["b"])})
    run_experiment(first, engine)
    noted = head_to_head(files, seeds=1, opponents={"beta": str(files["b"])}, paper={"beta": "50%"},
                         notes=["a note"])
    report = run_experiment(noted, engine, lambda r: pytest.fail(f"played {r} again"))
    assert report["config"]["paper"] == {"beta": "50%"} and report["config"]["notes"] == ["a note"]
    # finished, it loads no side: its files may be gone, and its rows move to another table
    shutil.rmtree(files["b"].parent)
    moved = head_to_head(files, seeds=1, opponents={"beta": str(files["b"])}, table="other", tables={"beta": "beyond"},
                         conclusions={"beta": "Beta is weak."})
    assert run_experiment(moved, engine, lambda r: pytest.fail(f"played {r} again"))["config"]["table"] == "other"
    text = write_report(engine, ["h2h"], tmp_path / "results.md").path.read_text()
    beyond = text.split("## Beyond the paper")[1].split("\n## ")[0]
    assert "| alpha against beta (h2h) |" in beyond and "## Headline" not in text
    assert "| Beta is weak. |" in beyond  # each row's conclusion, its last column


def _drawn(files, tmp_path, count, seed, draw_at_least=0, **extra):
    many = flat_population(tmp_path / "c", "gamma", [4, 5, 6, 7], [0.25] * 4)
    return parse_experiment({"name": "drawn", "kind": "nash_averaging", "episodes": EPISODES, "seeds": 1,
                             "games": 4, **extra,
                             "draw": {"count": count, "seed": seed, "at_least": draw_at_least,
                                      "from": {"a": str(files["a"]), "b": str(files["b"]), "c": str(many)}}}, "test")


def test_a_nash_averaging_can_draw_its_policies_from_trained_populations_by_a_seed(files, tmp_path):
    first = _drawn(files, tmp_path, 4, seed=11)
    assert first.policies == _drawn(files, tmp_path, 4, seed=11).policies  # the seed decides the draw
    assert len(first.policies) == 4 and len(set(first.policies.values())) == 4  # without replacement
    members = {f"{g}:{m}" for g, n, k in (("a", "alpha", 2), ("b", "beta", 1), ("c", "gamma", 4))
               for m in (f"{n}-{i}" for i in range(k))}
    assert set(first.policies) <= members
    for label, ref in first.policies.items():  # each is FILE#MEMBER of its group's file, in that group
        group, member = label.split(":")
        assert ref.endswith(f"population.json#{member}") and label in first.groups[group]
    draws = {tuple(_drawn(files, tmp_path, 4, seed=s).policies) for s in range(8)}
    assert len(draws) > 1  # another seed, another draw
    everyone = _drawn(files, tmp_path, 7, seed=0)
    assert set(everyone.policies) == members and everyone.matchups() == list(
        itertools.combinations(everyone.policies, 2))


def test_a_draw_of_more_than_there_are_or_of_a_file_that_is_not_a_population_is_refused(files, tmp_path):
    with pytest.raises(UserError, match=r"draw.count 8 is more than the 7 trained members of a, b, c"):
        _drawn(files, tmp_path, 8, seed=0)
    with pytest.raises(UserError, match=r"draw.from.x: "):
        parse_experiment({"name": "d", "kind": "nash_averaging",
                          "draw": {"count": 2, "from": {"x": str(tmp_path / "none.json")}}}, "test")


def refinement_folder(root: Path) -> Path:
    """A Stage III refinement's checkpoint folder as a refinement saves it: the high level copy and
    the Set it refined, with the shipped Attack as a skill it played frozen (its evaluation.json)."""
    from sim.options import DEFAULT_POOL
    from workers import checkpoint, highlevel

    folder = root / "refine-set-job7" / "checkpoint-00020"
    folder.mkdir(parents=True)
    stage2 = checkpoint.REPO / "checkpoints" / "league" / "stage2"
    leader = max(json.loads((stage2 / "population.json").read_text())["members"], key=lambda m: m["weight"])
    highlevel.save(folder / "high_level.pt", highlevel.HighLevelPolicy(DEFAULT_POOL.head_sizes),
                   {"heads": DEFAULT_POOL.describe()}, {"stage": 3, "steps": 2000, "updates": 20,
                                                        "parent": str(stage2 / leader["checkpoint"])})
    shutil.copyfile(checkpoint.shipped_checkpoint("set"), folder / "set.pt")
    # as a refinement writes it, absolute; here from another checkout: found from its league folder
    shipped = checkpoint.shipped_checkpoint("attack").relative_to(checkpoint.REPO)
    frozen = {"attack": f"/another/checkout/{shipped}"}
    (folder.parent / "evaluation.json").write_text(json.dumps({folder.name: {"update": 20, "frozen": frozen}}))
    return folder


def test_a_stage3_checkpoint_folder_plays_as_its_candidate_in_a_matchup_and_an_experiment(engine, tmp_path, capsys):
    from league.running.matchup import candidate_side
    from league.store.locations import stored, stored_json

    folder = refinement_folder(tmp_path)
    [spec] = candidate_side(folder).states
    assert spec == {"kind": "high_level", "path": str((folder / "high_level.pt").resolve()),
                    "skills": {"set": str((folder / "set.pt").resolve()),
                               "attack": "checkpoints/skills/attack.pt"}}
    assert main(["eval", "matchup", str(folder), "paper_bot", "--episodes", "4", "--seeds", "1", "--games", "4",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["a"].startswith(f"Stage III candidate {folder}") and sum(report["fault_counts"].values()) == 4
    # in an experiment it is registered with the skills its drones run, and plays from that row
    config = parse_experiment({"name": "candidate", "kind": "head_to_head", "episodes": EPISODES, "seeds": 1,
                               "games": 4, "subject": str(folder), "subject_label": "candidate",
                               "opponents": {"paper_bot": "paper_bot"}}, "test")
    run_experiment(config, engine)
    with read_session(engine) as s:
        [result] = s.scalars(sa.select(MatchResult)).all()
        assert result.wins + result.draws + result.losses == EPISODES
        from league.store.models import Policy
        row = s.scalars(sa.select(Policy).where(Policy.name == "candidate")).one()
        assert row.meta["skills"] == stored_json(spec["skills"]) and row.checkpoint_path == stored(spec["path"])
        # the training behind it: its 2,000 steps and all of the Stage II population's it started from
        assert row.meta["population_training_steps"] == 2000 + 7_628_800


def test_a_stage3_checkpoint_folder_exports_as_a_population_of_its_candidate(tmp_path, capsys):
    """`hcsp league export FOLDER --out DIR`: the candidate and every network its drones run are
    copied, the training behind it is stated, and the file plays as the folder does."""
    from league.running.matchup import candidate_side
    from workers.population_file import load_population_side

    folder = refinement_folder(tmp_path)
    out = tmp_path / "shipped"
    assert main(["league", "export", str(folder), "--out", str(out)]) == 0
    assert "7,630,800 environment steps of training behind it" in capsys.readouterr().out
    document = json.loads((out / "population.json").read_text())
    assert document["training"] == {"env_steps": 7_630_800, "parts": {"high-level": 7_628_800, "refinements": 2000}}
    [entry] = document["members"]
    assert entry["stage"] == 3 and entry["steps"] == 2000 and sorted(entry["skills"]) == ["attack", "set"]
    _, [side], weights = load_population_side(out / "population.json")
    [spec] = candidate_side(folder).states
    assert weights == [1.0] and sorted(side["skills"]) == sorted(spec["skills"])
    for key, path in side["skills"].items():  # the same networks, now from the exported folder
        assert Path(path).parent == (out / "skills").resolve()
        assert file_sha256(path) == file_sha256(spec["skills"][key])
    assert main(["eval", "matchup", str(out / "population.json"), "paper_bot", "--episodes", "4", "--seeds", "1",
                 "--games", "4", "--json"]) == 0
    assert sum(json.loads(capsys.readouterr().out)["fault_counts"].values()) == 4
    # a folder whose chain does not lead back to a population file is refused, naming it
    from workers import highlevel
    lone = tmp_path / "lone" / "checkpoint-00001"
    lone.mkdir(parents=True)
    highlevel.save(lone / "high_level.pt", highlevel.HighLevelPolicy((6, 3, 4)), {}, {"stage": 3, "steps": 1,
                                                                                    "parent": str(tmp_path / "x.pt")})
    assert main(["league", "export", str(lone), "--out", str(tmp_path / "none")]) == 2
    assert "does not lead back to a population file" in capsys.readouterr().err


@pytest.mark.parametrize("broken, message", [
    ("skill", "is a checkpoint of"),
    ("frozen", "the skills it played frozen are not there"),
])
def test_a_broken_stage3_checkpoint_folder_is_refused_by_name(tmp_path, capsys, broken, message):
    from workers import checkpoint

    folder = refinement_folder(tmp_path)
    if broken == "skill":  # a Set under Attack's name
        shutil.copyfile(checkpoint.shipped_checkpoint("set"), folder / "attack.pt")
    else:
        (folder.parent / "evaluation.json").write_text(json.dumps(
            {folder.name: {"frozen": {"attack": str(tmp_path / "gone.pt")}}}))
    code = main(["eval", "matchup", str(folder), "bot", "--episodes", "4", "--seeds", "1"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err, err


def test_an_experiment_takes_the_games_another_played_the_same_way_and_plays_only_the_rest(engine, files, tmp_path):
    def nash(name, policies, **extra):
        return parse_experiment({"name": name, "kind": "nash_averaging", "episodes": EPISODES, "seeds": 2,
                                 "games": 4, "policies": policies, **extra}, "test")

    first = run_experiment(nash("first", {"a0": f"{files['a']}#alpha-0", "b": str(files["b"])}), engine)
    # the same two sides under other labels, moved to another folder, and a third: only its pairs play
    moved = tmp_path / "moved"
    shutil.copytree(files["a"].parent, moved)
    played = []
    config = nash("second", {"random": "random", "x": f"{moved / 'population.json'}#alpha-0", "y": str(files["b"])},
                  reuse=["first"])
    second = run_experiment(config, engine, lambda r: played.append(r) if "reused_from" not in r else None)
    assert sorted((r["a"], r["b"]) for r in played) == [("random", "x")] * 2 + [("random", "y")] * 2
    ours = {(m["a"], m["b"]): m for m in second["matchups"]}
    theirs = first["matchups"][0]
    assert ours[("x", "y")]["reused"] == 2 and ours[("random", "x")]["reused"] == 0
    for k in ("wins", "draws", "losses", "point_ends"):
        assert ours[("x", "y")][k] == theirs[k]
    assert ours[("x", "y")]["env_steps"] == 0 and theirs["env_steps"] > 0  # this experiment spent nothing on it
    with read_session(engine) as s:
        [job, _] = [j for j in s.scalars(sa.select(Job).where(Job.run_id == second["run_id"], Job.kind == JOB_KIND))
                    if j.payload["a"] == "x"]
        results = s.scalars(sa.select(MatchResult).where(MatchResult.run_id == second["run_id"])).all()
    assert job.result["reused_from"]["experiment"] == "first" and job.result["reused_from"]["env_steps"] > 0
    assert len(results) == 6  # every matchup seed recorded under this experiment's own sides
    assert second["nash"]["labels"] == ["random", "x", "y"]
    text = write_report(engine, ["second"], tmp_path / "results.md").path.read_text()
    assert "A further 2 matchup seeds were taken from first" in text

    # a side whose files changed is played again, though its path and label are the same
    changed = flat_population(tmp_path / "b2", "beta", [9], [1.0])
    shutil.copy(changed, files["b"])
    third = nash("third", {"a0": f"{files['a']}#alpha-0", "b": str(files["b"])}, reuse=["first"])
    again = []
    shutil.copy(changed.parent / json.loads(changed.read_text())["members"][0]["checkpoint"], files["b"].parent)
    run_experiment(third, engine, again.append)
    assert len(again) == 2 and not any("reused_from" in r for r in again)
    with pytest.raises(UserError, match="reuse names 'nowhere', no experiment in this database"):
        run_experiment(nash("fourth", {"a0": "random", "b": "bot"}, reuse=["nowhere"]), engine)


def test_a_draw_can_take_at_least_so_many_from_every_population(files, tmp_path):
    for seed in range(6):
        config = _drawn(files, tmp_path, 4, seed=seed, draw_at_least=1)
        assert {label.split(":")[0] for label in config.policies} == {"a", "b", "c"} and len(config.policies) == 4
    assert _drawn(files, tmp_path, 4, seed=3, draw_at_least=1).policies == _drawn(
        files, tmp_path, 4, seed=3, draw_at_least=1).policies
    with pytest.raises(UserError, match=r"draw.from.b: 1 trained members, fewer than draw.at_least 2"):
        _drawn(files, tmp_path, 6, seed=0, draw_at_least=2)
    with pytest.raises(UserError, match=r"draw.count 2 is fewer than draw.at_least 1 from each of the 3"):
        _drawn(files, tmp_path, 2, seed=0, draw_at_least=1)


def test_a_drawn_nash_averaging_plays_resumes_and_is_read_back_without_its_files(engine, files, tmp_path):
    config = _drawn(files, tmp_path, 3, seed=5, draw_at_least=1)
    report = run_experiment(config, engine)
    assert report["complete"] and report["nash"]["labels"] == list(config.policies)
    assert sorted(report["nash"]["groups"]) == ["a", "b", "c"]  # one drawn member each, its population's group
    again = run_experiment(_drawn(files, tmp_path, 3, seed=5, draw_at_least=1), engine,
                           lambda r: pytest.fail(f"played {r} again"))
    assert again["nash"]["labels"] == report["nash"]["labels"]
    for folder in ("a", "b", "c"):  # the stored configuration holds its draw: no population file is read
        shutil.rmtree(tmp_path / folder)
    assert summary(engine, "drawn")["nash"]["labels"] == report["nash"]["labels"]


def test_the_experiment_command_says_which_matchup_seeds_it_took_from_another(engine, files, tmp_path, capsys):
    def preset(name, extra=""):
        path = tmp_path / f"{name}.toml"
        path.write_text(f'name = "{name}"\nkind = "nash_averaging"\nepisodes = {EPISODES}\nseeds = 1\ngames = 4\n'
                        f'{extra}[policies]\na0 = "{files["a"]}#alpha-0"\nb = "{files["b"]}"\n')
        return str(path)

    assert main(["eval", "experiment", preset("first"), "--db", str(engine.url)]) == 0
    capsys.readouterr()
    assert main(["eval", "experiment", preset("second", 'reuse = ["first"]\n'), "--db", str(engine.url)]) == 0
    shown = capsys.readouterr()
    assert "\"taken_from\": \"first\"" in shown.err  # a JSON progress line where stderr is not a terminal
