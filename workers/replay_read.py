"""Reading replays back: `hcsp replay inspect` and `hcsp replay plot`.

Uses the standard `mcap` reader and the published Foxglove protobuf schemas; a truncated or
corrupted file is a `UserError` naming the file, never a traceback.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import make_reader
from zstandard import ZstdError

from sim.errors import UserError
from sim.paths import writing
from sim.spec import WorldSpec
from workers.replay import METADATA_NAME


@dataclass
class Replay:
    path: Path
    metadata: dict[str, str]
    channels: dict[str, dict]  # topic -> {"schema", "encoding", "messages"}
    times_s: np.ndarray  # (T,) control-step times of /tf
    frames: list[str]  # child frame names, in /tf order
    positions: np.ndarray  # (T, frames, 3)
    rotations: np.ndarray  # (T, frames, 4) wxyz
    events: list[dict] = field(default_factory=list)
    attachments: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0]) if self.times_s.size else 0.0

    def outcome(self) -> dict | None:
        points = [e for e in self.events if e.get("type") == "point"]
        return points[-1] if points else None


# What reading a damaged MCAP file raises: the reader's own errors, a seek past a truncated end
# (OSError), a corrupt message (protobuf), a corrupt chunk (zstd), a length field too large for an
# index (OverflowError) or for one read's buffer (MemoryError: the allocation failed, nothing held)
DECODE_ERRORS = (McapError, struct.error, EOFError, ValueError, KeyError, RuntimeError, OSError, DecodeError,
                 ZstdError, OverflowError, MemoryError)


def unreadable(path: Path, exc: BaseException) -> UserError:
    """The error for a replay file that does not decode (one of `DECODE_ERRORS`)."""
    return UserError(f"{path} is not a readable hcsp MCAP replay (truncated or corrupted?): "
                     f"{type(exc).__name__}: {exc}")


def read_replay(path: str | Path) -> Replay:
    path = Path(path)
    try:
        found = path.is_file()
    except OSError as exc:  # a name too long, a folder above it that is a file
        raise UserError(f"replay file {str(path)!r} cannot be read: {exc.strerror}") from None
    if not found:
        raise UserError(f"replay file not found: {path}")
    try:
        return _read(path)
    except DECODE_ERRORS as exc:
        raise unreadable(path, exc) from None


def _read(path: Path) -> Replay:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("the file has no summary section (it was not closed properly)")
        metadata: dict[str, str] = {}
        for record in reader.iter_metadata():
            if record.name == METADATA_NAME:
                metadata.update(record.metadata)
        attachments = [a.name for a in reader.iter_attachments()]
        channels = {}
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            channels[channel.topic] = {"schema": schema.name if schema else None, "encoding": channel.message_encoding,
                                       "messages": int(counts.get(cid, 0))}
        times, positions, rotations, events, frames = [], [], [], [], []
        for _schema, channel, message in reader.iter_messages(topics=["/tf", "/events"]):
            if channel.topic == "/tf":
                tf = FrameTransforms()
                tf.ParseFromString(message.data)
                if not frames:
                    frames = [t.child_frame_id for t in tf.transforms]
                times.append(message.log_time / 1e9)
                positions.append([[t.translation.x, t.translation.y, t.translation.z] for t in tf.transforms])
                rotations.append([[t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z] for t in tf.transforms])
            else:
                events.append(json.loads(message.data))
    if not times:
        raise ValueError("no /tf messages")
    return Replay(path, metadata, channels, np.array(times), frames, np.array(positions), np.array(rotations),
                  events, attachments)


def inspect_replay(path: str | Path) -> dict:
    replay = read_replay(path)
    return {
        "file": str(replay.path),
        "metadata": replay.metadata,
        "attachments": replay.attachments,
        "channels": replay.channels,
        "control_steps": int(replay.times_s.size),
        "duration_s": round(replay.duration_s, 4),
        "timeline": replay.events,
        "outcome": replay.outcome(),
    }


TEAM_COLORS = ("#d9402f", "#3366d9")  # team 0 (x > 0), team 1 (x < 0)
MARGIN_M = 0.5  # around the court and the paths, so that nothing runs off a view


def plot_replay(path: str | Path, out: str | Path, what: str = "plot file") -> Path:
    """Top and side views of ball and drone paths over the court and net, hits and the end marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = draw_replay(read_replay(path))
    out = Path(out)
    try:
        with writing(out, what):
            out.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(out, dpi=90, bbox_inches="tight")  # the legend sits beside the top view
    finally:
        plt.close(fig)
    return out


def draw_replay(replay: Replay):
    """The figure of `plot_replay`: paths coloured by team, legal hits (o) and illegal ones (x) at
    the ball, and the point's end (*) at the drone that made the fault, or at the ball."""
    import matplotlib.pyplot as plt

    court = WorldSpec().court
    teams = WorldSpec().teams
    ball = replay.frames.index("ball")
    fig, (top, side) = plt.subplots(2, 1, figsize=(10, 8), gridspec_kw={"height_ratios": [1, 1]})
    hx, hy = court.half_length, court.half_width
    top.add_patch(plt.Rectangle((-hx, -hy), 2 * hx, 2 * hy, color="#d9b98a", zorder=0))
    top.plot([0, 0], [-hy, hy], color="k", lw=2, label="net")
    side.plot([-hx, hx], [0, 0], color="#8a6d3b", lw=3)
    side.plot([0, 0], [0, court.net_height], color="k", lw=3)
    labelled: set[int] = set()
    for name in replay.frames:
        if not name.startswith("drone"):
            continue
        team = teams[int(name.removeprefix("drone"))]
        label = None if team in labelled else f"team {team} ({'x > 0' if team == 0 else 'x < 0'})"
        labelled.add(team)
        p = replay.positions[:, replay.frames.index(name)]
        top.plot(p[:, 0], p[:, 1], color=TEAM_COLORS[team], lw=1, alpha=0.7, label=label)
        side.plot(p[:, 0], p[:, 2], color=TEAM_COLORS[team], lw=1, alpha=0.7)
    b = replay.positions[:, ball]
    for ax, (u, v) in ((top, (0, 1)), (side, (0, 2))):
        ax.plot(b[:, u], b[:, v], color="#ff8c00", lw=2, label="ball" if ax is top else None)
    for event in replay.events:
        t = min(int(np.searchsorted(replay.times_s, event["time_s"])), len(b) - 1)
        if event["type"] == "hit":
            marker = "o" if event.get("legal", True) else "x"
            top.plot(b[t, 0], b[t, 1], marker, color="k")
            side.plot(b[t, 0], b[t, 2], marker, color="k")
        elif event["type"] == "point":
            drone = event.get("drone")
            where = b[t] if drone is None else replay.positions[t, replay.frames.index(f"drone{drone}")]
            by = "" if drone is None else f", drone {drone} of team {event.get('team')}"
            label = f"{event.get('reason')}{by} (winner {event.get('winner')})"
            top.plot(where[0], where[1], "*", color="red", ms=14, label=label)
            side.plot(where[0], where[2], "*", color="red", ms=14)
    every = replay.positions.reshape(-1, 3)
    x = (min(-hx, every[:, 0].min()) - MARGIN_M, max(hx, every[:, 0].max()) + MARGIN_M)
    y = (min(-hy, every[:, 1].min()) - MARGIN_M, max(hy, every[:, 1].max()) + MARGIN_M)
    z = (0.0, max(court.net_height, every[:, 2].max()) + MARGIN_M)
    top.set(xlim=x, ylim=y, aspect="equal", title=f"{replay.path.name}: top view", xlabel="x (m)", ylabel="y (m)")
    side.set(xlim=x, ylim=z, title="side view", xlabel="x (m)", ylabel="z (m)")
    top.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig
