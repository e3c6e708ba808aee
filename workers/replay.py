"""MCAP replays of rollouts, the writer: files that open in Foxglove.

One file per episode. Channels:
- `/scene`: `foxglove.SceneUpdate` (protobuf), once: court, net, each drone (frame and racket,
  locked to its frame) and the ball.
- `/tf`: `foxglove.FrameTransforms` (protobuf) per control step: `court` -> `drone{i}`, `ball`.
- `/events`, `/decisions`, `/actions`, `/rewards`, `/observations`: the project's own JSON
  messages (`jsonschema` encoding; schemas below), events always, decisions when the caller has
  them, actions per step, rewards and observations when asked.
Metadata record `hcsp` (run, job, policies, seed, outcome, reason, ...) and the config as an
attachment. Chunks are bounded (the Python reader loads whole chunks) and zstd-compressed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from sim.referee import EpisodeRecord
from sim.spec import WorldSpec

CHUNK_SIZE = 256 * 1024
WORLD_FRAME = "court"
METADATA_NAME = "hcsp"
TEAM_COLORS = ((0.85, 0.25, 0.2), (0.2, 0.4, 0.85))

JSON_SCHEMAS: dict[str, dict] = {
    "hcsp.Event": {
        "type": "object",
        "properties": {
            "type": {"type": "string", "enum": ["hit", "net_crossing", "point"]},
            "time_s": {"type": "number"},
            "drone": {"type": ["integer", "null"]},
            "team": {"type": ["integer", "null"]},
            "legal": {"type": "boolean"},
            "reason": {"type": "string"},
            "winner": {"type": ["integer", "null"]},
        },
        "required": ["type", "time_s"],
    },
    "hcsp.Decision": {
        "type": "object",
        "properties": {"team": {"type": "integer"}, "roles": {"type": "object"}},
        "required": ["team", "roles"],
    },
    "hcsp.Actions": {
        "type": "object",
        "properties": {"prt": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}},
        "required": ["prt"],
    },
    "hcsp.Rewards": {"type": "object", "properties": {"values": {"type": "array"}}, "required": ["values"]},
    "hcsp.Observations": {"type": "object", "properties": {"values": {"type": "array"}}, "required": ["values"]},
}
JSON_TOPICS = {"/events": "hcsp.Event", "/decisions": "hcsp.Decision", "/actions": "hcsp.Actions",
               "/rewards": "hcsp.Rewards", "/observations": "hcsp.Observations"}


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=0, y=0, z=0, w=1))


def scene_update(spec: WorldSpec) -> SceneUpdate:
    """Court, net, drones (locked to their frames) and ball, as Foxglove scene entities."""
    court, drone, ball = spec.court, spec.drone, spec.ball
    entities = [
        SceneEntity(frame_id=WORLD_FRAME, id="court", cubes=[CubePrimitive(
            pose=_pose(z=-0.005), size=Vector3(x=2 * court.half_length, y=2 * court.half_width, z=0.01),
            color=_color((0.8, 0.65, 0.45)))]),
        SceneEntity(frame_id=WORLD_FRAME, id="net", cubes=[CubePrimitive(
            pose=_pose(z=court.net_height / 2),
            size=Vector3(x=2 * court.net_half_thickness, y=2 * court.half_width, z=court.net_height),
            color=_color((0.95, 0.95, 0.95), 0.5))]),
    ]
    for i, team in enumerate(spec.teams):
        fx, fy, fz = drone.frame_half
        entities.append(SceneEntity(
            frame_id=f"drone{i}", id=f"drone{i}", frame_locked=True,
            cubes=[CubePrimitive(pose=_pose(), size=Vector3(x=2 * fx, y=2 * fy, z=2 * fz),
                                 color=_color(TEAM_COLORS[team]))],
            cylinders=[CylinderPrimitive(pose=_pose(z=drone.racket_z),
                                         size=Vector3(x=2 * drone.racket_radius, y=2 * drone.racket_radius,
                                                      z=2 * drone.racket_half_height),
                                         bottom_scale=1.0, top_scale=1.0, color=_color((0.9, 0.9, 0.2), 0.8))],
        ))
    entities.append(SceneEntity(frame_id="ball", id="ball", frame_locked=True, spheres=[SpherePrimitive(
        pose=_pose(), size=Vector3(x=2 * ball.radius, y=2 * ball.radius, z=2 * ball.radius),
        color=_color((1.0, 0.5, 0.0)))]))
    return SceneUpdate(entities=entities)


def frame_transforms(qpos: np.ndarray, n_drones: int, stamp_ns: int) -> FrameTransforms:
    """Transforms court -> drone{i} and -> ball from one world's qpos (nq,)."""
    transforms = []
    names = [f"drone{i}" for i in range(n_drones)] + ["ball"]
    for k, name in enumerate(names):
        p, q = qpos[7 * k : 7 * k + 3], qpos[7 * k + 3 : 7 * k + 7]  # wxyz
        t = FrameTransform(parent_frame_id=WORLD_FRAME, child_frame_id=name,
                           translation=Vector3(x=p[0], y=p[1], z=p[2]),
                           rotation=Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]))
        t.timestamp.FromNanoseconds(stamp_ns)
        transforms.append(t)
    return FrameTransforms(transforms=transforms)


class ReplayWriter:
    """Writes one episode. Use as a context manager; `finish` records the outcome."""

    def __init__(self, output: str | Path | IO[bytes], spec: WorldSpec, metadata: dict[str, Any] | None = None,
                 config_text: str | None = None, chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(output) if isinstance(output, (str, Path)) else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("wb")
            output = self._file
        self.spec = spec
        self.metadata = {k: str(v) for k, v in (metadata or {}).items()}
        self.writer = Writer(output, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="hcsp")
        self.channels: dict[str, int] = {}
        for name, cls in (("/scene", SceneUpdate), ("/tf", FrameTransforms)):
            schema = self.writer.register_schema(name=cls.DESCRIPTOR.full_name, encoding="protobuf",
                                                 data=build_file_descriptor_set(cls).SerializeToString())
            self.channels[name] = self.writer.register_channel(topic=name, message_encoding="protobuf",
                                                               schema_id=schema)
        for topic, schema_name in JSON_TOPICS.items():
            schema = self.writer.register_schema(name=schema_name, encoding="jsonschema",
                                                 data=json.dumps(JSON_SCHEMAS[schema_name]).encode())
            self.channels[topic] = self.writer.register_channel(topic=topic, message_encoding="json", schema_id=schema)
        if config_text is not None:
            self.writer.add_attachment(create_time=0, log_time=0, name="config.toml", media_type="application/toml",
                                       data=config_text.encode())
        self._sequence = 0
        self._scene_sent = False
        self.last_ns = 0
        self.last_step_s = 0.0

    def _write(self, topic: str, data: bytes, stamp_ns: int) -> None:
        self._sequence += 1
        self.writer.add_message(channel_id=self.channels[topic], log_time=stamp_ns, publish_time=stamp_ns,
                                data=data, sequence=self._sequence)
        self.last_ns = max(self.last_ns, stamp_ns)

    def _json(self, topic: str, payload: dict, stamp_ns: int) -> None:
        self._write(topic, json.dumps(payload, separators=(",", ":")).encode(), stamp_ns)

    def step(self, time_s: float, qpos: np.ndarray, actions: np.ndarray | None = None,
             rewards: np.ndarray | None = None, observations: np.ndarray | None = None) -> None:
        """One control step of one world: its qpos (nq,) after the step, and what else is asked."""
        stamp = round(time_s * 1e9)
        self.last_step_s = time_s
        if not self._scene_sent:
            self._write("/scene", scene_update(self.spec).SerializeToString(), 0)
            self._scene_sent = True
        self._write("/tf", frame_transforms(qpos, self.spec.n_drones, stamp).SerializeToString(), stamp)
        if actions is not None:
            self._json("/actions", {"prt": np.round(actions, 5).tolist()}, stamp)
        if rewards is not None:
            self._json("/rewards", {"values": np.round(rewards, 6).tolist()}, stamp)
        if observations is not None:
            self._json("/observations", {"values": np.round(observations, 6).tolist()}, stamp)

    def event(self, time_s: float, **fields: Any) -> None:
        self._json("/events", {"time_s": round(time_s, 4), **fields}, round(time_s * 1e9))

    def decision(self, time_s: float, team: int, roles: dict[str, Any]) -> None:
        self._json("/decisions", {"team": team, "roles": roles}, round(time_s * 1e9))

    def finish(self, record: EpisodeRecord | None) -> dict[str, str]:
        """Writes the outcome (an event and the metadata record) and closes the file."""
        meta = dict(self.metadata)
        if record is not None:
            self.event(record.time_s, type="point", reason=str(record.reason), winner=record.winner,
                       team=record.team, drone=record.drone)
            meta.update({"outcome": "draw" if record.winner is None else f"team {record.winner} wins",
                         "winner": "" if record.winner is None else str(record.winner),
                         "reason": str(record.reason), "time_s": f"{record.time_s:.3f}",
                         "touches": json.dumps(list(record.touches))})
        self.writer.add_metadata(METADATA_NAME, meta)
        self.writer.finish()
        if self.path is not None:
            self._file.close()
        return meta


class EpisodeRecorder:
    """Records sampled episodes of a batched `VolleyballGame` to one MCAP file each.

    Call `step(game_step, actions)` after every game step; a new point in each world is recorded
    with probability `rate` (1.0 records every episode, as evaluation matchups may ask).
    Finished files are returned by `step` as (path, metadata) pairs.
    """

    def __init__(self, game, out_dir: str | Path, rate: float, seed: int = 0, metadata: dict[str, Any] | None = None,
                 config_text: str | None = None, log_actions: bool = True, prefix: str = "episode",
                 auto_begin: bool = True) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"replay rate must be in [0, 1], got {rate}")
        self.game, self.out_dir, self.rate = game, Path(out_dir), rate
        self.rng = np.random.default_rng(seed)
        self.metadata, self.config_text = dict(metadata or {}), config_text
        self.log_actions, self.prefix = log_actions, prefix
        self.writers: dict[int, ReplayWriter] = {}
        self.count = 0
        self.auto_begin = auto_begin
        if auto_begin:
            self.begin(np.arange(game.batch))

    def begin(self, worlds: np.ndarray, metadata: dict[int, dict[str, Any]] | None = None) -> None:
        """Points that start now in `worlds` (after a reset); each is logged with probability
        `rate`. Callers that reset games themselves (`auto_begin=False`) call this after. Every
        point begun is an episode numbered from 0 (or the number its `metadata` gives under
        "episode"); a logged one's file is PREFIX-<episode>.mcap and its metadata says that episode."""
        if self.rate <= 0.0:
            return
        numbers = self.count + np.arange(worlds.size)
        self.count += worlds.size
        chosen = self.rng.random(worlds.size) < self.rate
        qpos = self.game.sim.qpos()
        for b, number in zip(worlds[chosen], numbers[chosen], strict=True):
            given = (metadata or {}).get(int(b), {})
            episode = int(given.get("episode", number))
            path = self.out_dir / f"{self.prefix}-{episode:06d}.mcap"
            meta = {**self.metadata, **given, "episode": episode, "world": int(b),
                    "serving_team": int(self.game.serving[b])}
            writer = ReplayWriter(path, self.game.spec, meta, self.config_text)
            writer.step(0.0, qpos[b])
            self.writers[int(b)] = writer

    def step(self, step, actions: np.ndarray | None = None) -> list[tuple[Path, dict[str, str]]]:
        """Logs one game step of the recorded worlds; returns the files of episodes that ended."""
        finished: list[tuple[Path, dict[str, str]]] = []
        records = {int(b): r for b, r in zip(np.flatnonzero(step.done), step.records, strict=True)}
        dt = self.game.spec.physics.control_dt
        for b, writer in list(self.writers.items()):
            t = writer.last_step_s + dt
            writer.step(t, step.final_qpos[b], actions=actions[b] if actions is not None and self.log_actions else None)
            for drone in np.flatnonzero(step.hits[b]):
                writer.event(t, type="hit", drone=int(drone), team=int(self.game.spec.teams[drone]),
                             legal=bool(step.judged.legal_hits[b, drone]))
            if step.crossed[b]:
                writer.event(t, type="net_crossing")
            if b in records:
                finished.append((writer.path, writer.finish(records[b])))
                del self.writers[b]
        if self.auto_begin and step.reset.any():
            self.begin(np.flatnonzero(step.reset))
        return finished

    def decisions(self, games: np.ndarray, teams: np.ndarray, roles: list[dict[str, Any]]) -> None:
        """High-level decisions made before the next step, in recorded worlds (`/decisions`)."""
        dt = self.game.spec.physics.control_dt
        for g, team, chosen in zip(games, teams, roles, strict=True):
            writer = self.writers.get(int(g))
            if writer is not None:
                writer.decision(writer.last_step_s + dt, int(team), chosen)

    def close(self) -> list[tuple[Path, dict[str, str]]]:
        """Closes the episodes still running (no outcome yet)."""
        out = [(w.path, w.finish(None)) for w in self.writers.values()]
        self.writers.clear()
        return out
