"""The quickstart preset end to end at a smaller budget, as `make run` runs it: Stage II, one Set
refinement that grows the skill pool, the Stage III high level over it, then the finish (Stage III
against Stage II, heatmaps, replays, the summary); a second run of the finished run says so."""

from __future__ import annotations

import json
import re
import subprocess
import tomllib
from pathlib import Path

import sqlalchemy as sa

from league.store.db import open_database, read_session
from league.store.models import Policy, SkillPoolVersion
from tests.e2e.test_smoke import HCSP, REPO, clean_env, ray_tmp  # noqa: F401  (ray_tmp is a fixture)
from workers.population_file import load_population_side

QUICKSTART = REPO / "presets" / "quickstart.toml"
# the quickstart's own sections and keys, at a test's budget (every other setting as shipped)
SMALLER = {
    "workers": {"games_per_worker": 4},
    "high_level": {"rollout_steps": 50, "min_steps": 400, "max_steps": 800},
    "stage3": {"updates": 2, "checkpoint_every": 1, "rollout_steps": 100, "games": 4, "eval_episodes": 4,
               "threshold": 0.0},
    "evaluation": {"episodes": 4, "budget_episodes": 100},
    "finish": {"episodes": 4, "games": 4, "replay_points": 2},
}


def toml_text(config: dict) -> str:
    def value(v) -> str:
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()

    return "\n".join(f"[{section}]\n" + "\n".join(f"{k} = {value(v)}" for k, v in keys.items()) + "\n"
                     for section, keys in config.items())


def smaller_quickstart(path: Path, artifacts: Path) -> Path:
    config = tomllib.loads(QUICKSTART.read_text())
    for section, keys in SMALLER.items():
        assert set(keys) <= set(config[section]), f"the quickstart preset has no {section}.{set(keys)}"
        config[section].update(keys)
    config["run"]["artifacts"] = str(artifacts)
    path.write_text(toml_text(config))
    return path


def test_the_quickstart_runs_end_to_end_and_a_second_run_says_it_is_complete(tmp_path, ray_tmp):  # noqa: F811
    artifacts = tmp_path / "art"
    preset = smaller_quickstart(tmp_path / "quickstart.toml", artifacts)
    db = f"sqlite:///{tmp_path / 'quickstart.db'}"
    command = [HCSP, "league", "run", str(preset), "--db", db, "--cpus", "2"]
    out = subprocess.run(command, cwd=tmp_path, env=clean_env(ray_tmp), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    stages = {json.loads(line)["progress"]["stage"] for line in out.stderr.splitlines()
              if line.startswith('{"progress"')}
    assert {"seed", "train", "evaluate", "refine", "stage3_train", "done"} <= stages
    # the summary: what ran, the figures, where the files are, what to run next
    text = out.stdout
    assert "population stage2: 2 members" in text and "population stage3: 1 members" in text
    assert "refined set: checkpoints' win rates vs its opponents" in text and "kept: the pool grew" in text
    assert "stage3 vs stage2: win rate" in text and "next (" in text and "hcsp api" in text
    assert "source .venv/bin/activate" in text  # how to reach hcsp from the shell make run left
    summary = json.loads((artifacts / "summary.json").read_text())
    h = summary["head_to_head"]
    assert h["wins"] + h["draws"] + h["losses"] == 4 and 0.0 <= h["win_rate"] <= 1.0
    assert 0.0 <= h["decisive_rate"] <= 1.0 and sum(sum(c.values()) for c in h["point_ends"].values()) == 4
    assert "points ended:" in text
    assert h["experiment"] == "quickstart-stage3-vs-stage2"
    assert any("hcsp report quickstart" in c for c in summary["next"])
    for name in ("stage2", "stage3"):
        assert Path(summary["populations"][name]["heatmap"]).read_bytes()[:4] == b"\x89PNG"
    replays = sorted((artifacts / "replays" / "head_to_head").glob("*.mcap"))
    assert len(replays) == 2
    # the Stage III population plays from its exported file, refined Set included
    label, sides, weights = load_population_side(summary["populations"]["stage3"]["population_file"])
    [side] = sides
    assert [r["skill"] for r in side["refined"]] == ["set"] and Path(side["refined"][0]["path"]).is_file()
    # the database: the grown pool version (SecPass 3 -> 4 options) filled by the refined Set, whose
    # parent is the shipped Set; the Stage III high level built for it
    engine = open_database(db)
    with read_session(engine) as s:
        versions = s.scalars(sa.select(SkillPoolVersion).order_by(SkillPoolVersion.version)).all()
        assert [v.version for v in versions] == [1, 2]
        sec_pass = [e for e in versions[1].entries if e.role == "SecPass"]
        assert len(sec_pass) == 4 and len(versions[1].entries) == 6 + 4 + 4
        refined = s.get(Policy, sec_pass[3].policy_id)
        assert (refined.kind, refined.skill, refined.stage) == ("skill", "set", 3)
        assert s.get(Policy, refined.parent_id).name == "skill-set"
        key = refined.name.removeprefix("skill-")  # set@ and its sha256's prefix
        stage3 = s.scalars(sa.select(Policy).where(Policy.run_id == summary["run"]["id"], Policy.stage == 3,
                                                   Policy.kind == "high_level")).one()
        assert stage3.meta["skill_pool_version"] == 2 and stage3.meta["refined"][0]["skill"] == "set"
    engine.dispose()
    # the report from this database: the run (members, curves, the refinement, its budget) and the
    # finish's head-to-head, which is an experiment kept in the database
    report = [HCSP, "report", "quickstart", "quickstart-stage3-vs-stage2", "--db", db, "--out",
              str(tmp_path / "docs" / "results.md")]
    written = subprocess.run(report, cwd=tmp_path, env=clean_env(ray_tmp), capture_output=True, text=True, timeout=120)
    assert written.returncode == 0, written.stderr[-3000:]
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "## Training run: quickstart" in text and "## Head-to-head: quickstart-stage3-vs-stage2" in text
    assert f"| stage2 | {h['wins']} / {h['draws']} / {h['losses']} |" in text
    # ... and the run's own section says what its finish played, from that experiment
    assert ("Its Stage III against its own Stage II (stage3 against stage2, experiment "
            f"'quickstart-stage3-vs-stage2', 4 episodes x 1 seeds): {h['wins']} / {h['draws']} / {h['losses']}, "
            f"{100 * h['win_rate']:.1f}% [") in text
    assert "Stage III refinement of set" in text and "learning curves" in text
    # the refined skill before and after (Set sends no ball over the net: no in-court figure)
    assert re.search(r"\| set \| \d+ \| [\d,]+ \(\d+(, stopped early)?\) \| \d+, [\d.]+% \| (yes|no) \| "
                     r"[\d.]+% / [\d.]+% \| - \|", text), text
    # the pool at each step: the shipped one, then SecPass grown by the kept Set (goto, set, set_hover, set@...)
    assert "| 1 | the shipped skills | " in text and f"kept {key} | " in text and "| 6, 3, 4 |" in text
    assert f"| goto, set, set_hover, {key} | " in text and "| 6, 4, 4 |" in text
    assert (tmp_path / "docs" / "results-quickstart-curves.png").is_file()
    again = subprocess.run(command, cwd=tmp_path, env=clean_env(ray_tmp), capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "is complete" in again.stdout and "stage3 vs stage2: win rate" in again.stdout
    assert '{"run"' not in again.stderr  # no Ray was started
