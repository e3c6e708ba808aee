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
from mcap.exceptions import McapError
from mcap.reader import make_reader

from sim.errors import UserError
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


def read_replay(path: str | Path) -> Replay:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"replay file not found: {path}")
    try:
        return _read(path)
    except (McapError, struct.error, EOFError, ValueError, KeyError, RuntimeError) as exc:
        raise UserError(f"{path} is not a readable hcsp MCAP replay (truncated or corrupted?): "
                        f"{type(exc).__name__}: {exc}") from None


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


def plot_replay(path: str | Path, out: str | Path) -> Path:
    """Top and side views of ball and drone paths over the court and net, hits and the end marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    replay = read_replay(path)
    ball = replay.frames.index("ball")
    drones = [i for i, name in enumerate(replay.frames) if name.startswith("drone")]
    fig, (top, side) = plt.subplots(2, 1, figsize=(9, 8), gridspec_kw={"height_ratios": [1, 1]})
    top.add_patch(plt.Rectangle((-6, -3), 12, 6, color="#d9b98a", zorder=0))
    top.plot([0, 0], [-3, 3], color="k", lw=2, label="net")
    side.plot([-6, 6], [0, 0], color="#8a6d3b", lw=3)
    side.plot([0, 0], [0, 2.43], color="k", lw=3, label="net")
    colors = ["#d9402f"] * 3 + ["#3366d9"] * 3
    for k, i in enumerate(drones):
        p = replay.positions[:, i]
        top.plot(p[:, 0], p[:, 1], color=colors[k % 6], lw=1, alpha=0.7)
        side.plot(p[:, 0], p[:, 2], color=colors[k % 6], lw=1, alpha=0.7)
    b = replay.positions[:, ball]
    for ax, (u, v) in ((top, (0, 1)), (side, (0, 2))):
        ax.plot(b[:, u], b[:, v], color="#ff8c00", lw=2, label="ball")
    for event in replay.events:
        t = np.searchsorted(replay.times_s, event["time_s"]) if replay.times_s.size else 0
        t = min(int(t), len(b) - 1)
        if event["type"] == "hit":
            marker = "o" if event.get("legal", True) else "x"
            top.plot(b[t, 0], b[t, 1], marker, color="k")
            side.plot(b[t, 0], b[t, 2], marker, color="k")
        elif event["type"] == "point":
            label = f"{event.get('reason')} (winner {event.get('winner')})"
            top.plot(b[t, 0], b[t, 1], "*", color="red", ms=14, label=label)
            side.plot(b[t, 0], b[t, 2], "*", color="red", ms=14)
    top.set(xlim=(-8, 8), ylim=(-5, 5), aspect="equal", title=f"{replay.path.name}: top view", xlabel="x (m)",
            ylabel="y (m)")
    side.set(xlim=(-8, 8), ylim=(0, max(6.0, float(b[:, 2].max()) + 0.5)), title="side view", xlabel="x (m)",
             ylabel="z (m)")
    top.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
