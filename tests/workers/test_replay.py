"""MCAP replays: exact read-back, Foxglove schemas, bad files, plots, database registration."""

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from league.cli import main
from league.running.replays import register_replay
from league.store.db import open_database, read_session
from league.store.models import Replay
from sim.errors import UserError
from sim.game import VolleyballGame
from workers.replay import EpisodeRecorder
from workers.replay_read import draw_replay, inspect_replay, plot_replay, read_replay


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """Four games logged in full, with the states and records the game produced."""
    out = tmp_path_factory.mktemp("replays")
    game = VolleyballGame(4, seed=3, nthread=1)
    game.reset()
    recorder = EpisodeRecorder(game, out, rate=1.0, metadata={"run": "r1", "job": "7"}, config_text="x = 1\n")
    rng = np.random.default_rng(0)
    truth = {b: [game.sim.qpos()[b].copy()] for b in range(4)}
    records, files = {}, {}
    while len(files) < 4:
        actions = np.clip(0.242 + 0.05 * rng.standard_normal((4, 6, 4)), -1, 1)
        step = game.step(actions)
        for b in range(4):
            if b not in files:
                truth[b].append(step.final_qpos[b].copy())
        for path, meta in recorder.step(step, actions):
            files.setdefault(int(meta["world"]), path)  # the first episode of each world
        for b, record in zip(np.flatnonzero(step.done), step.records, strict=True):
            records.setdefault(int(b), record)
    recorder.close()
    game.close()
    return out, files, truth, records


def test_a_logged_episode_reads_back_to_the_game_states_and_outcome(logged):
    _, files, truth, records = logged
    for b, path in files.items():
        replay = read_replay(path)
        states = np.array(truth[b])
        positions = states[:, :49].reshape(len(states), 7, 7)[..., :3]
        assert replay.positions.shape == positions.shape
        np.testing.assert_allclose(replay.positions, positions, atol=1e-6)
        outcome = replay.outcome()
        assert outcome["reason"] == str(records[b].reason) and outcome["winner"] == records[b].winner
        assert replay.metadata["reason"] == str(records[b].reason) and replay.metadata["run"] == "r1"
        assert replay.attachments == ["config.toml"]


def test_messages_decode_with_the_published_foxglove_schemas(logged):
    _, files, _, _ = logged
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        seen = set()
        for schema, channel, message in reader.iter_messages():
            if schema.encoding == "protobuf":
                published = {"foxglove.SceneUpdate": SceneUpdate,
                             "foxglove.FrameTransforms": FrameTransforms}[schema.name]
                decoded = published()
                decoded.ParseFromString(message.data)
                # and with the schema the file itself carries
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                assert cls.FromString(message.data).SerializeToString() == decoded.SerializeToString()
                if schema.name == "foxglove.SceneUpdate":
                    assert {e.id for e in decoded.entities} >= {"court", "net", "ball", "drone0", "drone5"}
                else:
                    assert [t.child_frame_id for t in decoded.transforms][-1] == "ball"
            else:
                assert schema.encoding == "jsonschema"
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
            seen.add(channel.topic)
    assert {"/scene", "/tf", "/events", "/actions"} <= seen


def test_truncated_or_corrupted_files_get_a_clear_error(logged, tmp_path, capsys):
    _, files, _, _ = logged
    data = files[0].read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    corrupted = tmp_path / "corrupted.mcap"
    corrupted.write_bytes(b"\x00" * 100 + data[100:])
    for bad in (truncated, corrupted):
        with pytest.raises(UserError, match="not a readable hcsp MCAP replay"):
            inspect_replay(bad)
        assert main(["replay", "inspect", str(bad)]) == 2
        assert "Traceback" not in capsys.readouterr().err
    assert main(["replay", "inspect", str(tmp_path / "missing.mcap")]) == 2


def _damaged(data: bytes, tmp_path, n: int = 24):
    """The file cut at several lengths, and with single bits flipped across it."""
    rng = np.random.default_rng(1)
    for k, cut in enumerate(np.linspace(8, len(data) - 1, 8).astype(int)):
        path = tmp_path / f"cut-{k}.mcap"
        path.write_bytes(data[:cut])
        yield path
    for k in range(n):
        flipped = bytearray(data)
        i = int(rng.integers(len(data)))
        flipped[i] ^= 1 << int(rng.integers(8))
        path = tmp_path / f"flip-{k}.mcap"
        path.write_bytes(bytes(flipped))
        yield path


def test_inspect_and_plot_answer_any_damaged_file_in_one_line_or_read_it(logged, tmp_path, capsys):
    _, files, _, _ = logged
    for bad in _damaged(files[0].read_bytes(), tmp_path):
        for argv in (["replay", "inspect", str(bad)], ["replay", "plot", str(bad), "--out", str(tmp_path / "p.png")]):
            code = main(argv)
            err = capsys.readouterr().err
            assert code in (0, 2) and "Traceback" not in err, (bad.name, argv[1], err[-500:])
            if code == 2:
                assert err.startswith("hcsp: error: ") and len(err.strip().splitlines()) == 1, err


def test_inspect_json_gives_channels_counts_timeline_and_outcome(logged, capsys):
    _, files, _, records = logged
    assert main(["replay", "inspect", str(files[0]), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["channels"]["/tf"]["messages"] == result["control_steps"]
    assert result["channels"]["/scene"]["messages"] == 1
    assert result["timeline"][-1]["type"] == "point"
    assert result["outcome"]["reason"] == str(records[0].reason)


def test_plot_writes_a_png_that_changes_with_the_replay(logged, tmp_path):
    _, files, _, _ = logged
    pngs = [plot_replay(files[b], tmp_path / f"{b}.png") for b in (0, 1)]
    blobs = [p.read_bytes() for p in pngs]
    assert all(b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) > 10_000 for b in blobs)
    assert blobs[0] != blobs[1]


def test_plot_marks_a_drone_fault_at_the_drone_keys_the_teams_and_shows_every_path(logged):
    import matplotlib.pyplot as plt

    _, files, _, records = logged
    kinds = set()
    for b, path in files.items():
        replay = read_replay(path)
        fig = draw_replay(replay)
        top, side = fig.axes
        t = min(int(np.searchsorted(replay.times_s, records[b].time_s)), len(replay.times_s) - 1)
        drone = records[b].drone
        expected = replay.positions[t, replay.frames.index("ball" if drone is None else f"drone{drone}")]
        (star,) = [line for line in top.get_lines() if line.get_marker() == "*"]
        np.testing.assert_allclose(np.ravel(star.get_data()), expected[:2])
        (star,) = [line for line in side.get_lines() if line.get_marker() == "*"]
        np.testing.assert_allclose(np.ravel(star.get_data()), expected[[0, 2]])
        legend = [text.get_text() for text in top.get_legend().get_texts()]
        assert "team 0 (x > 0)" in legend and "team 1 (x < 0)" in legend
        every = replay.positions.reshape(-1, 3)
        for ax, (u, v) in ((top, (0, 1)), (side, (0, 2))):
            (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
            assert x0 <= min(-6.0, every[:, u].min()) and x1 >= max(6.0, every[:, u].max())
            assert y0 <= every[:, v].min() and y1 >= every[:, v].max()
        plt.close(fig)
        kinds.add(drone is None)
    assert kinds == {True, False}  # a ball fault and a drone fault among the logged points


def test_replays_are_registered_under_the_artifact_dir(logged, tmp_path):
    out, files, _, _ = logged
    engine = open_database(f"sqlite:///{tmp_path / 'league.db'}")
    replay = read_replay(files[0])
    rid = register_replay(engine, files[0], out, metadata=replay.metadata, duration_s=replay.duration_s)
    with read_session(engine) as session:
        row = session.get(Replay, rid)
        assert row.path == files[0].name and row.size_bytes == files[0].stat().st_size
        assert row.meta["reason"] == replay.metadata["reason"]
    with pytest.raises(ValueError):
        register_replay(engine, files[0], tmp_path / "elsewhere", metadata={}, duration_s=1.0)


@pytest.mark.parametrize("rate", [1.0, 0.5])
def test_a_matchup_replay_file_is_named_by_the_episode_its_metadata_gives(tmp_path, rate):
    """A played matchup's replay file seedS-episode-N.mcap holds scheduled episode N (its
    metadata says so), whether every episode is logged or only a share."""
    from workers import flat
    from workers.config import PPOConfig
    from workers.rollout import Rollouts

    small = PPOConfig(hidden=[8])
    side = [flat.state_of(flat.new_policy(0, small), small)]
    out = Rollouts(4).play(side, [1.0], side, [1.0], 6, 5, {"dir": str(tmp_path), "rate": rate, "metadata": {}})
    assert out["replays"] and (rate < 1.0 or len(out["replays"]) == 6)
    numbers = []
    for logged in out["replays"]:
        path = Path(logged["path"])
        number = int(path.stem.removeprefix("seed5-episode-"))
        assert int(logged["meta"]["episode"]) == number and int(read_replay(path).metadata["episode"]) == number
        numbers.append(number)
    assert len(set(numbers)) == len(numbers) and set(numbers) <= set(range(6))
    if rate == 1.0:
        assert sorted(numbers) == list(range(6))


def test_the_chain_counts_every_hit_of_a_side_but_the_serve_by_role(tmp_path, capsys):
    folder = tmp_path / "replays"
    assert main(["eval", "matchup", "bot", "bot", "--episodes", "8", "--seeds", "1", "--games", "8",
                 "--replays", str(folder)]) == 0
    capsys.readouterr()
    files = sorted(folder.glob("*.mcap"))
    assert len(files) == 8
    counted = {"a": 0, "b": 0}
    for path in files:
        replay = inspect_replay(path)
        ours = int(replay["metadata"]["side_a_team"])
        hits = [e for e in replay["timeline"] if e["type"] == "hit"][1:]  # the serve left out
        counted["a"] += sum(int(e["team"]) == ours for e in hits)
        counted["b"] += sum(int(e["team"]) != ours for e in hits)
    for side in ("a", "b"):
        assert main(["replay", "chain", str(folder), "--side", side, "--json"]) == 0
        chain = json.loads(capsys.readouterr().out)
        roles = chain["roles"]
        assert chain["points"] == 8 and list(roles) == ["FirstPass", "SecPass", "Att"]
        assert sum(r["hits"] for r in roles.values()) == counted[side] > 0
        assert all(sum(r["next"].values()) == r["hits"] for r in roles.values())
        # the rule-based team passes to its setter, and its setter to its attacker
        assert roles["FirstPass"]["next"].get("to SecPass", 0) > 0 and roles["SecPass"]["next"].get("to Att", 0) > 0
    assert main(["replay", "chain", str(tmp_path / "nothing")]) == 2
    assert "no MCAP replays (*.mcap) in" in capsys.readouterr().err
    assert main(["replay", "chain", str(folder), "--side", "c"]) == 2
    assert "side 'c': one of a, b" in capsys.readouterr().err
    (folder / "zz-cut.mcap").write_bytes(files[0].read_bytes()[:100])  # a file cut short among good ones
    assert main(["replay", "chain", str(folder)]) == 2
    assert "zz-cut.mcap is not a readable hcsp MCAP replay" in capsys.readouterr().err
