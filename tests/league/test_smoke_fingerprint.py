"""The smoke preset's run, reduced to what the Coordinator decides, equals the recorded one.

`presets/smoke.toml` (every flat job kind: train_flat, matchup, nash_average) runs on the
session's Ray into a fresh SQLite database, and its fingerprint must equal
`tests/league/data/smoke_fingerprint.json`, recorded from the Coordinator before it was split
into modules by concern. Compared, because the Coordinator decides them:

- the jobs in id order: kind, state, and the payload's fields (a matchup's sides by policy name,
  its episodes and seed; a training's generation; the Nash average's population by name);
- the policies in id order: name, kind, stage, skill;
- per matchup pair (by policy name) the number of results recorded, and their episodes;
- how many meta-strategies and Nash-averaging evaluations the run recorded.

Not compared, because they are legitimately nondeterministic: timings and the job results'
numbers (a training's updates join its workers' rollouts in the order they finish, so trained
weights, their checkpoints' sha256 and the matchups' win counts depend on scheduling), worker
names and attempts (a heartbeat under load may requeue a job; the run's counts stay right).

Record it afresh with `python -m tests.league.test_smoke_fingerprint` (only when the run's jobs
are meant to change).
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa

from league.running.config import LeagueConfig, load_config
from league.store.db import open_database, read_session
from league.store.models import Job, MatchResult, MetaStrategy, NashEvaluation, Policy, Population, Run

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "presets" / "smoke.toml"
RECORDED = Path(__file__).parent / "data" / "smoke_fingerprint.json"


def smoke_config(artifacts: Path) -> LeagueConfig:
    config = load_config(SMOKE)
    config.run.artifacts = str(artifacts)
    return config


def run_smoke(config: LeagueConfig, url: str, max_steps: int = 5000) -> None:
    """The smoke run on the connected Ray, driven to its end, its Coordinator stopped afterwards."""
    import ray

    from league.running.coordinator import start

    coordinator = start(config, url)
    try:
        for _ in range(max_steps):
            progress = ray.get(coordinator.step.remote(0.5))
            if progress["done"]:
                assert progress["error"] is None, progress["error"]
                return
        raise AssertionError(f"the smoke run did not end in {max_steps} steps: {progress}")
    finally:
        ray.kill(coordinator, no_restart=True)


def fingerprint(engine: sa.Engine, run_name: str) -> dict[str, Any]:
    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == run_name)).one()
        policies = s.scalars(sa.select(Policy).where(Policy.run_id == run.id).order_by(Policy.id)).all()
        names = {p.id: p.name for p in policies}
        populations = {p.id: p.name for p in s.scalars(sa.select(Population).where(Population.run_id == run.id))}
        job_rows = s.scalars(sa.select(Job).where(Job.run_id == run.id).order_by(Job.id)).all()
        results = s.scalars(sa.select(MatchResult).where(MatchResult.run_id == run.id)).all()
        strategies = s.scalar(sa.select(sa.func.count()).select_from(MetaStrategy)
                              .where(MetaStrategy.population_id.in_(list(populations))))
        nash = s.scalar(sa.select(sa.func.count()).select_from(NashEvaluation).where(NashEvaluation.run_id == run.id))

    def payload(p: dict[str, Any]) -> dict[str, Any]:
        out = dict(p)
        for side in ("a", "b"):
            if side in out:
                out[side] = names[out[side]]
        if "population_id" in out:
            out["population"] = populations[out.pop("population_id")]
        return out

    played: Counter = Counter()
    episodes: Counter = Counter()
    for r in results:
        pair = f"{names[r.side_a_policy_id]} vs {names[r.side_b_policy_id]}"
        played[pair] += 1
        episodes[pair] += r.episodes
    return {
        "jobs": [{"kind": j.kind, "state": j.state, "payload": payload(j.payload)} for j in job_rows],
        "policies": [{"name": p.name, "kind": p.kind, "stage": p.stage, "skill": p.skill} for p in policies],
        "results_per_matchup": {pair: {"results": played[pair], "episodes": episodes[pair]}
                                for pair in sorted(played)},
        "meta_strategies": strategies,
        "nash_evaluations": nash,
    }


@pytest.mark.usefixtures("ray_cluster")
def test_the_smoke_run_gives_the_recorded_jobs_policies_and_results(tmp_path, sqlite_url):
    config = smoke_config(tmp_path / "artifacts")
    run_smoke(config, sqlite_url)
    engine = open_database(sqlite_url)
    try:
        assert fingerprint(engine, config.run.name) == json.loads(RECORDED.read_text())
    finally:
        engine.dispose()


def main(out: Path = RECORDED) -> None:
    """Runs the smoke preset on a local Ray into a fresh database and writes its fingerprint."""
    import tempfile

    from workers.raylocal import connect

    connect(None, 2)
    with tempfile.TemporaryDirectory() as folder:
        url = f"sqlite:///{Path(folder) / 'league.db'}"
        config = smoke_config(Path(folder) / "artifacts")
        run_smoke(config, url)
        engine = open_database(url)
        found = fingerprint(engine, config.run.name)
        engine.dispose()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(found, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else RECORDED)
