"""Live 3v3 play with the skill pool: the team controller, its high levels, and eval matchup sides."""

import json

import numpy as np
import pytest
import torch

from league.cli import main
from sim.frames import TEAM_SIGN, mirror_quat
from sim.game import VolleyballGame
from sim.options import DEFAULT_POOL, RECEIVER_READY, SERVE_ANCHOR, skill_obs
from sim.tasks import Attack, GoTo, Serve
from workers import checkpoint, highlevel
from workers.config import SkillTrainConfig
from workers.hierarchy import Bot, RandomHighLevel, load_pool_skills
from workers.skills import load_skills
from workers.team_controller import TeamController


@pytest.fixture(scope="module")
def skills():
    torch.set_num_threads(1)
    return load_pool_skills()[0]


class CountingHighLevel(RandomHighLevel):
    """A random high level that records which seats it was asked for, step by step."""

    def __init__(self, seed=0):
        super().__init__(seed=seed)
        self.asked: list[np.ndarray] = []

    def choose(self, obs, seats):
        self.asked.append(np.asarray(seats).copy())
        return super().choose(obs, seats)


def live_game(skills, batch, seed):
    """B games at their first point, a controller over them, and every seat played by player 0."""
    game = VolleyballGame(batch, seed=seed, nthread=1)
    game.reset()
    controller = TeamController(batch, skills)
    controller.new_points(np.arange(batch), game.serving.copy())
    return game, controller, np.zeros((batch, 2), dtype=np.int64)


def run(game, controller, players, seats, steps, each=None):
    view = game._observe()
    for _ in range(steps):
        actions = controller.act(view, seats, players)
        step = game.step(actions)
        controller.observe(step, game.serving)
        if each is not None:
            each(step)
        view = step.view


def test_heads_are_asked_only_at_events(skills):
    batch = 12
    game, controller, seats = live_game(skills, batch, seed=4)
    player = CountingHighLevel(seed=1)
    expected = [np.arange(batch)]  # every game decides at the first step
    hit_open = np.zeros(batch, dtype=bool)

    def each(step):
        nonlocal hit_open
        hit_open |= (step.hits > 0).any(axis=1)
        left = hit_open & ~step.on_racket
        hit_open &= step.on_racket
        expected.append(np.flatnonzero(step.reset | step.crossed | left))

    asked_per_step = []

    def act_and_log(view, seats_, players):
        before = len(player.asked)
        out = original(view, seats_, players)
        new = player.asked[before:]
        asked_per_step.append(np.sort(np.concatenate(new)) if new else np.zeros(0, dtype=np.int64))
        return out

    original = controller.act
    controller.act = act_and_log
    run(game, controller, [player], seats, 250, each)
    game.close()
    for step, (asked, events) in enumerate(zip(asked_per_step, expected, strict=False)):
        both_teams = np.sort(np.concatenate([events * 2, events * 2 + 1]))
        assert np.array_equal(asked, both_teams), step
    calls = sum(a.size for a in asked_per_step)
    assert 0 < calls < 0.2 * 250 * batch * 2  # events are rare next to 50 Hz steps
    assert any(e.size for e in expected[1:])  # hits or crossings happened after the start


def test_serve_override_holds_whatever_the_heads_choose(skills):
    batch = 16
    game, controller, seats = live_game(skills, batch, seed=9)
    sid = controller.sid
    rows = np.arange(batch)
    checked = {"serve": 0, "serve_hover": 0, "goto": 0, "receive": 0}
    view = game._observe()
    received = 0  # points whose override ended with the receiving team's touch
    for _ in range(300):
        served, serving, on = controller.served.copy(), game.serving.copy(), controller.serve_on.copy()
        actions = controller.act(view, seats, [RandomHighLevel(seed=int(controller.decisions))])
        skill = controller.last_skill
        _, target, _ = controller.assignments()
        server, receiver = skill[rows, serving, 0], skill[rows, 1 - serving, 0]
        assert (server[on & ~served] == sid["serve"]).all() and (server[on & served] == sid["serve_hover"]).all()
        assert (receiver[on & ~served] == sid["goto"]).all() and (receiver[on & served] == sid["receive"]).all()
        assert np.allclose(target[rows[on & ~served], 1 - serving[on & ~served], 0], RECEIVER_READY)
        for name, mask in (("serve", on & ~served), ("serve_hover", on & served), ("goto", on & ~served),
                           ("receive", on & served)):
            checked[name] += int(mask.sum())
        step = game.step(actions)
        controller.observe(step, game.serving)
        touched = (step.judged.legal_hits.reshape(batch, 2, 3)[rows, 1 - serving] > 0).any(axis=1)
        assert not (controller.serve_on & on & touched & ~step.reset).any()
        received += int((on & touched & ~step.reset).sum())
        view = step.view
    game.close()
    assert all(count > 0 for count in checked.values()), checked
    assert received > 0


def _copy_drone(game, task, drone_from, team, slot):
    """Puts the task's drone `drone_from` and ball into game world 0 as `team`'s drone `slot`."""
    tq, tv, ta = task.sim.qpos()[:1], task.sim.qvel()[:1], task.sim.act()[:1]
    q, v, a = game.sim.qpos().copy(), game.sim.qvel().copy(), game.sim.act().copy()
    d, k, sign = 3 * team + slot, drone_from, TEAM_SIGN[team]
    n_task = task.n
    q[0, 7 * d:7 * d + 3] = tq[0, 7 * k:7 * k + 3] * sign
    quat = tq[:, 7 * k + 3:7 * k + 7]
    q[0, 7 * d + 3:7 * d + 7] = (mirror_quat(quat) if team else quat)[0]
    v[0, 6 * d:6 * d + 3] = tv[0, 6 * k:6 * k + 3] * sign
    v[0, 6 * d + 3:6 * d + 6] = tv[0, 6 * k + 3:6 * k + 6]  # body-frame rates
    a[0, 4 * d:4 * d + 4] = ta[0, 4 * k:4 * k + 4]
    q[0, 42:45] = tq[0, 7 * n_task:7 * n_task + 3] * sign
    v[0, 36:39] = tv[0, 6 * n_task:6 * n_task + 3] * sign
    game.sim.set_states(np.arange(1), game.sim.make_states(q[:1], v[:1], a[:1]))
    game.referee.touched[0] = False
    return game._observe()


@pytest.mark.parametrize("team", [0, 1])
def test_live_skill_input_equals_training_input(team):
    game = VolleyballGame(1, seed=0, nthread=1)
    game.reset()
    one = np.zeros(1, dtype=np.int64)
    # Serve: the live serve aims at the anchor box's centre
    serve = Serve(1, seed=3, nthread=1)
    serve.reset()
    serve.anchor[:] = SERVE_ANCHOR
    view = _copy_drone(game, serve, 0, team, 0)
    live = skill_obs("serve", view, one, one + team, one)
    np.testing.assert_allclose(live, serve.observe(), atol=1e-12)
    # GoTo: a position skill with its target
    goto = GoTo(1, seed=5, nthread=1)
    goto.reset()
    view = _copy_drone(game, goto, 0, team, 2)
    live = skill_obs("goto", view, one, one + team, one + 2, target=goto.target)
    np.testing.assert_allclose(live, goto.observe(), atol=1e-12)
    # Attack: a chained skill with a side, in the state its training episode starts from
    partners, _ = load_skills(Attack.chained, SkillTrainConfig())
    attack = Attack(1, seed=7, nthread=1, partners=partners, bank_size=16)
    attack.reset()
    view = _copy_drone(game, attack, attack.trained, team, 2)
    live = skill_obs("attack", view, one, one + team, one + 2, side=attack.side)
    np.testing.assert_allclose(live, attack.observe(), atol=1e-12)
    for task in (serve, goto, attack):
        task.close()
    game.close()


def test_batching_by_skill_gives_each_drones_own_actions(skills):
    batch = 8
    game, controller, seats = live_game(skills, batch, seed=2)
    bot = Bot()
    run(game, controller, [bot], seats, 60)  # into the point: several skills active at once
    view = game._observe()
    actions = controller.act(view, seats, [bot]).reshape(batch, 2, 3, 4)
    skill, target, side = controller.assignments()
    assert len(np.unique(skill)) >= 3
    for g in range(batch):
        for t in range(2):
            for r in range(3):
                name = controller.names[skill[g, t, r]]
                obs = skill_obs(name, view, np.array([g]), np.array([t]), np.array([r]), target[g, t, r][None],
                                side[g, t, r][None])
                alone = np.clip(skills[name](obs)[0], -1, 1)
                np.testing.assert_allclose(actions[g, t, r], alone, atol=1e-5)
    game.close()


def test_bot_against_bot_plays_legal_points(tmp_path, capsys):
    replays = tmp_path / "replays"
    code = main(["eval", "matchup", "bot", "bot", "--episodes", "16", "--seeds", "1", "--games", "16",
                 "--replays", str(replays), "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    rally = report["rally"]
    assert rally["points"] == 16 and sum(report["fault_counts"].values()) == 16
    assert rally["hits_per_point"] >= 2.0  # serves are received and set, not just served
    assert rally["net_crossings_per_point"] >= 1.0
    assert rally["drone_fault_share"] <= 0.5
    assert 0.0 <= rally["second_attack_share"] <= 1.0
    files = sorted(replays.glob("*.mcap"))
    assert len(files) == 16 == report["replays"]["files"]
    from workers.replay_read import read_replay

    replay = read_replay(files[0])
    assert replay.channels["/decisions"]["messages"] > 0 and replay.outcome() is not None
    assert any(e["type"] == "hit" for e in replay.events)


def test_bot_passes_toward_the_side_the_ball_comes_down_on():
    bot = Bot()
    obs = np.zeros((2, 100))
    obs[:, 84:96] = np.tile([0.0, 1.0], 6)  # nobody touched
    obs[:, 97] = 1.0  # the ball in the other half
    obs[:, 99] = 1.0  # a rally
    obs[:, 78:81] = [-1.5, 0.0, 3.5]
    obs[:, 81:84] = [[5.0, 1.5, 2.0], [5.0, -1.5, 2.0]]  # coming over, to our +y and to our -y
    choice = bot.choose(obs, np.arange(2))
    names = [DEFAULT_POOL.heads[0][c].name for c in choice[:, 0]]
    assert names == ["pass_left", "pass_right"]
    # after its SecPass's touch, Att attacks, on the other side in the next possession
    obs[:, 84:90] = [0.0, 1.0, 1.0, 0.0, 0.0, 1.0]
    first = DEFAULT_POOL.heads[2][bot.choose(obs[:1], np.array([5]))[0, 2]].name
    obs[:, 84:90] = [0.0, 1.0, 0.0, 1.0, 0.0, 1.0]
    bot.choose(obs[:1], np.array([5]))
    obs[:, 84:90] = [0.0, 1.0, 1.0, 0.0, 0.0, 1.0]
    second = DEFAULT_POOL.heads[2][bot.choose(obs[:1], np.array([5]))[0, 2]].name
    assert {first, second} == {"attack_left", "attack_right"}


def _first_attacks(seed):
    """The side of each of 64 seats' first attack, for a Bot with this seed."""
    bot = Bot(seed=seed)
    obs = np.zeros((64, 100))
    obs[:, 84:90] = [0.0, 1.0, 1.0, 0.0, 0.0, 1.0]  # SecPass has touched: Att attacks
    obs[:, 99] = 1.0
    return [DEFAULT_POOL.heads[2][c].name for c in bot.choose(obs, np.arange(64))[:, 2]]


def test_the_bots_first_attack_side_is_drawn_per_seat_and_seeded():
    """Left first in every game would make a game's first point another Bot than its later ones (a
    best response won 0.31 of 250 such first points and 0.44 of later ones)."""
    sides = _first_attacks(0)
    assert set(sides) == {"attack_left", "attack_right"}
    assert 16 < sides.count("attack_left") < 48
    assert _first_attacks(0) == sides and _first_attacks(1) != sides


def test_matchup_sides_random_and_high_level_checkpoints(tmp_path, capsys):
    path = tmp_path / "hl.pt"
    highlevel.save(path, highlevel.HighLevelPolicy(DEFAULT_POOL.head_sizes), pool={"heads": DEFAULT_POOL.describe()})
    code = main(["eval", "matchup", str(path), "random", "--episodes", "4", "--seeds", "1", "--games", "4", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["a"].startswith("high_level checkpoint") and report["b"] == "a uniformly random high level"
    assert sum(report["fault_counts"].values()) == 4


@pytest.mark.parametrize("side, message", [
    ("robot", "is not a side"),
    ("missing.pt", "is not a side"),
    ("skill", "is a checkpoint of the skill 'serve'"),
    ("garbage", "is not an hcsp checkpoint"),
    ("folder", "is a directory"),
])
def test_matchup_refuses_bad_sides_by_name(side, message, tmp_path, capsys):
    refs = {"robot": "robot", "missing.pt": str(tmp_path / "missing.pt"),
            "skill": str(checkpoint.shipped_checkpoint("serve")), "folder": str(tmp_path)}
    if side == "garbage":
        (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
        refs["garbage"] = str(tmp_path / "garbage.pt")
    from league.db import open_database

    url = f"sqlite:///{tmp_path / 'league.db'}"
    open_database(url).dispose()  # a league to look names up in (a read never creates one)
    code = main(["eval", "matchup", "bot", refs[side], "--episodes", "4", "--seeds", "1", "--db", url])
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert "Traceback" not in err and "weights_only" not in err


def test_high_level_checkpoint_for_other_heads_is_refused(tmp_path):
    path = tmp_path / "grown.pt"
    highlevel.save(path, highlevel.HighLevelPolicy((6, 4, 4)), pool={})
    with pytest.raises(Exception, match=r"built for heads \[6, 4, 4\]"):
        highlevel.load(path, head_sizes=DEFAULT_POOL.head_sizes)
    policy, manifest = highlevel.load(path)
    assert manifest["kind"] == "high_level" and policy.choose(np.zeros((3, 100))).shape == (3, 3)


def test_hierarchy_and_stage2_benches_report_their_ratios():
    from workers.bench_hierarchy import bench_hierarchy, bench_stage2

    live = bench_hierarchy(batch=8, nthread=1, seconds=0.5)
    assert live["ratio"] == pytest.approx(live["hierarchy_steps_per_s"] / live["raw_steps_per_s"], rel=1e-2)
    assert live["skill_forward_passes_per_step"] >= 1
    loop = bench_stage2(batch=8, nthread=1, rollout_steps=60, updates=1)
    assert loop["ratio"] == pytest.approx(loop["stage2_steps_per_s"] / loop["raw_steps_per_s"], rel=1e-2)
    assert 0.0 < loop["update_share"] < 1.0 and loop["transitions_per_update"] > 0
