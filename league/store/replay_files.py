"""Where a registered replay's file lies: under its run's artifact directory, by the path the
league recorded (``league.running.replays``), never by a path a client names."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from sqlalchemy.orm import Session

from league.store.errors import UnknownId
from league.store.models import Replay, Run

# The artifact directory a run gets when its config's [run] artifacts is unset (league.running.config);
# written here too because league.running.config needs workers, which readers of the database may lack.
RUNS_FOLDER = "runs"  # every run's default artifact directory lies in it: the default root to serve
DEFAULT_ARTIFACTS = RUNS_FOLDER + "/{name}/artifacts"


def run_artifact_dir(run: Run, workdir: Path) -> Path:
    """The run's artifact directory; a relative one is relative to ``workdir`` (where the league ran)."""
    section = run.config.get("run") if isinstance(run.config, dict) else None
    configured = section.get("artifacts") if isinstance(section, dict) else None
    if not isinstance(configured, str | None):
        raise ValueError(f"run {run.id}'s artifacts {configured!r} is not a directory name")
    directory = Path(configured or DEFAULT_ARTIFACTS.format(name=run.name))
    return directory if directory.is_absolute() else workdir / directory


def replay_file(session: Session, replay_id: int, workdir: Path, roots: Sequence[Path],
                database_dir: Path | None = None) -> tuple[Replay, Path]:
    """The replay and its file: under its run's artifact directory (a replay of no run: under one
    of ``roots``). A run's artifact directory named relative (as the league records it, from the
    folder it ran in) is looked for from ``workdir`` and then from ``database_dir`` (the folder of
    a SQLite database file, where the folder or its tail is looked for: ``checkpoints/league/x``
    as ``x`` beside the database, so a copied database beside its copied folders plays), and is
    served when it stays inside that folder; one named absolute only inside one of ``roots``, the
    directories the reader serves (a stored config names any directory it likes). A file that is
    missing, or that would leave its directory or the roots, or a name the system cannot hold, is
    a ``FileNotFoundError`` saying which."""
    replay = session.get(Replay, replay_id)
    if replay is None:
        raise UnknownId("replay", [replay_id])
    resolved_roots = [root.resolve() for root in roots]
    outside = False
    try:
        if replay.run_id is None:
            places = [(root, resolved_roots) for root in resolved_roots]
        else:
            run = session.get(Run, replay.run_id)
            recorded = run_artifact_dir(run, Path())
            if recorded.is_absolute():
                places = [(recorded.resolve(), resolved_roots)]
            else:  # the league's own folder, served inside the folder it is found from
                places = [((workdir / recorded).resolve(), [*resolved_roots, workdir.resolve()])]
                if database_dir is not None:  # the recorded folder, or its tail, beside the database file
                    base = database_dir.resolve()
                    places += [(base.joinpath(*recorded.parts[k:]).resolve(), [base])
                               for k in range(len(recorded.parts))]
        for directory, allowed in places:
            path = (directory / replay.path).resolve()
            if not path.is_relative_to(directory):
                raise FileNotFoundError(f"replay {replay_id}'s recorded path leaves its artifact directory")
            if not any(path.is_relative_to(root) for root in allowed):
                outside = True
                continue
            if path.is_file():
                return replay, path
    except (ValueError, OSError) as exc:  # a NUL byte, a name too long for the system, a config not a name
        if isinstance(exc, FileNotFoundError):
            raise
        raise FileNotFoundError(f"replay {replay_id}'s recorded location is not a file name ({exc})") from None
    if outside:
        raise FileNotFoundError(f"replay {replay_id}'s file lies outside the directories this API serves; serve "
                                "its run's artifact folder with hcsp api --artifacts DIR")
    raise FileNotFoundError(f"replay {replay_id}'s file is missing from its artifact directory (looked for from "
                            "the folder hcsp api runs in and from the database's folder)")


def replay_frames(path: Path, every: int = 1) -> dict:
    """A replay decoded for drawing (the dashboard's viewer): frame names, each drone's team, the
    control-step times and positions (every ``every``-th step, to the millimetre), the events,
    and the court's size. A file that does not decode is a `UserError` naming it."""
    from sim.spec import WorldSpec
    from workers.replay_read import read_replay

    replay = read_replay(path)
    spec = WorldSpec()
    court = spec.court
    return {
        "frames": replay.frames,
        "teams": [int(t) for t in spec.teams],
        "times_s": [round(float(t), 4) for t in replay.times_s[::every]],
        "positions": replay.positions[::every].round(3).tolist(),
        "events": replay.events,
        "court": {"half_length": court.half_length, "half_width": court.half_width, "net_height": court.net_height},
        "every": every,
    }
