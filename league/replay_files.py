"""Where a registered replay's file lies: under its run's artifact directory, by the path the
league recorded (``league.replays``), never by a path a client names."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy.orm import Session

from league.errors import UnknownId
from league.models import Replay, Run

# The artifact directory a run gets when its config's [run] artifacts is unset (league.config);
# written here too because league.config needs workers, which readers of the database may lack.
DEFAULT_ARTIFACTS = "runs/{name}/artifacts"


def run_artifact_dir(run: Run, workdir: Path) -> Path:
    """The run's artifact directory; a relative one is relative to ``workdir`` (where the league ran)."""
    section = run.config.get("run") if isinstance(run.config, dict) else None
    configured = section.get("artifacts") if isinstance(section, dict) else None
    directory = Path(configured or DEFAULT_ARTIFACTS.format(name=run.name))
    return directory if directory.is_absolute() else workdir / directory


def replay_file(session: Session, replay_id: int, workdir: Path, artifacts: Path | None = None) -> tuple[Replay, Path]:
    """The replay and its file. ``artifacts`` overrides the run's artifact directory (and serves
    replays that belong to no run). A file that is missing, or whose recorded path would leave
    the directory, is a ``FileNotFoundError`` saying which."""
    replay = session.get(Replay, replay_id)
    if replay is None:
        raise UnknownId("replay", [replay_id])
    if artifacts is None and replay.run_id is None:
        raise FileNotFoundError(f"replay {replay_id} belongs to no run: serve it with an artifact directory given")
    root = artifacts if artifacts is not None else run_artifact_dir(session.get(Run, replay.run_id), workdir)
    root = root.resolve()
    path = (root / replay.path).resolve()
    if not path.is_relative_to(root):
        raise FileNotFoundError(f"replay {replay_id}'s recorded path leaves its artifact directory")
    if not path.is_file():
        raise FileNotFoundError(f"replay {replay_id}'s file is missing from its artifact directory")
    return replay, path
