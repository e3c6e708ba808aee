"""Registering MCAP replays in the league database, so that the API can list and serve them."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select

from league.running.config import LeagueConfig
from league.store.db import with_retry, write_session
from league.store.locations import shown_json, stored_json
from league.store.models import Replay
from sim.tomlfiles import to_toml


def matchup_replay(config: LeagueConfig, artifacts: str | Path, job_id: int, a: int, b: int) -> dict[str, Any]:
    """What a worker playing a matchup job is told about its replays (`workers.rollout.Rollouts.play`):
    the folder ARTIFACTS/replays/job<id>, the share of episodes logged, the metadata each file
    carries, and the run's config, attached to each file as config.toml."""
    replays = config.replays
    return {"dir": str(Path(artifacts) / "replays" / f"job{job_id}"),
            "rate": 1.0 if replays.all_evaluation_episodes else replays.rate,
            "metadata": {"run": config.run.name, "job": job_id, "policies": f"{a} vs {b}"},
            # locations as the database keeps them, and no absolute one: the file is served to clients
            "config": to_toml(shown_json(stored_json(config.model_dump(mode="json", exclude_none=True))))}


def register_replay(engine: Engine, path: str | Path, artifact_dir: str | Path, *, metadata: dict[str, str],
                    duration_s: float, episodes: int = 1, run_id: int | None = None,
                    job_id: int | None = None) -> int:
    """Records a replay file that lies under `artifact_dir` (once per path); returns its id."""
    path, artifact_dir = Path(path).resolve(), Path(artifact_dir).resolve()
    relative = path.relative_to(artifact_dir)  # ValueError if the file is outside the artifacts
    digest = hashlib.sha256(path.read_bytes()).hexdigest()

    def write() -> int:
        with write_session(engine) as session:
            existing = session.scalar(select(Replay.id).where(Replay.path == str(relative)))
            if existing is not None:  # a redone job wrote the same file again: one row
                return existing
            row = Replay(run_id=run_id, job_id=job_id, path=str(relative), sha256=digest,
                         size_bytes=path.stat().st_size, episodes=episodes, duration_s=duration_s,
                         meta=dict(metadata))
            session.add(row)
            session.flush()
            return row.id

    return with_retry(write)
