"""Live 3v3 play with the skill pool: the team controller, its high levels, and eval matchup sides."""

import json
import os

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
from workers.hierarchy import Bot, PaperBot, RandomHighLevel, load_pool_skills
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
    assert sum(sum(c.values()) for c in report["point_ends"].values()) == 16
    a = report["average"]["a"]
    assert a["decisive_rate"] == (a["wins"] / (a["wins"] + a["losses"]) if a["wins"] + a["losses"] else 0.5)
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


def _team_obs(n, own_half, touched=(False, False, False), serve=False):
    """(n, 100) team observations with only what the rule-based high levels read set."""
    obs = np.zeros((n, 100))
    for r, hit in enumerate(touched):
        obs[:, 84 + 2 * r:86 + 2 * r] = [1.0, 0.0] if hit else [0.0, 1.0]
    obs[:, 96 if own_half else 97] = 1.0
    obs[:, 98 if serve else 99] = 1.0
    obs[:, 78:81] = [-3.0 if own_half else 3.0, 0.0, 2.0]
    return obs


def _names(choice):
    return [DEFAULT_POOL.heads[r][int(c)].name for r, c in enumerate(choice)]


HOVERING = ["hover", "hover", "hover"]


def test_the_paper_bot_plays_one_exchange_then_hovers_for_the_rest_of_the_point():
    bot, seat = PaperBot(seed=3), np.array([7])
    # the point starts with the ball in the other half: this team receives, at its posts
    assert _names(bot.choose(_team_obs(1, False, serve=True), seat)[0]) == ["goto_middle", "goto", "goto"]
    assert _names(bot.choose(_team_obs(1, True), seat)[0]) == ["goto_middle", "goto", "goto"]
    # FirstPass received: SecPass sets; SecPass set: Att attacks; Att hit: everyone hovers
    assert _names(bot.choose(_team_obs(1, True, (True, False, False)), seat)[0]) == ["hover", "set", "goto"]
    attack = _names(bot.choose(_team_obs(1, True, (True, True, False)), seat)[0])
    assert attack[:2] == ["hover", "hover"] and attack[2] in ("attack_left", "attack_right")
    assert _names(bot.choose(_team_obs(1, True, (True, True, True)), seat)[0]) == HOVERING
    # whatever comes back in this point, it hovers: a new possession (touches cleared) included
    for obs in (_team_obs(1, False), _team_obs(1, True), _team_obs(1, True, (True, False, False))):
        assert _names(bot.choose(obs, seat)[0]) == HOVERING
    # the next point starts its turn again
    bot.new_points(seat)
    assert _names(bot.choose(_team_obs(1, False, serve=True), seat)[0]) == ["goto_middle", "goto", "goto"]


def test_the_paper_bot_hovers_when_its_exchange_left_its_half_without_an_attack():
    bot, seat = PaperBot(), np.array([0])
    bot.choose(_team_obs(1, False, serve=True), seat)
    bot.choose(_team_obs(1, True, (True, False, False)), seat)  # received
    assert _names(bot.choose(_team_obs(1, False), seat)[0]) == HOVERING  # the pass went over
    assert _names(bot.choose(_team_obs(1, True), seat)[0]) == HOVERING


def test_the_paper_bots_serving_team_hovers_for_the_whole_point():
    bot, seat = PaperBot(), np.array([2])
    for obs in (_team_obs(1, True, serve=True), _team_obs(1, False), _team_obs(1, True),
                _team_obs(1, True, (True, False, False)), _team_obs(1, True, (True, True, False))):
        assert _names(bot.choose(obs, seat)[0]) == HOVERING


def _paper_attacks(bot, seats):
    """The side each seat attacks to in one point of a PaperBot (a fresh point for every seat)."""
    bot.new_points(seats)
    n = seats.size
    bot.choose(_team_obs(n, False, serve=True), seats)
    return [DEFAULT_POOL.heads[2][c].name for c in bot.choose(_team_obs(n, True, (True, True, False)), seats)[:, 2]]


def test_the_paper_bots_attack_side_is_fixed_within_a_point_drawn_per_point_and_seeded():
    seats = np.arange(64)
    bot = PaperBot(seed=0)
    first = _paper_attacks(bot, seats)
    again = [DEFAULT_POOL.heads[2][c].name for c in bot.choose(_team_obs(64, True, (True, True, False)), seats)[:, 2]]
    assert again == first  # asked again within the point: the same side
    assert set(first) == {"attack_left", "attack_right"} and 16 < first.count("attack_left") < 48
    second = _paper_attacks(bot, seats)
    assert second != first  # drawn again at each point
    assert _paper_attacks(PaperBot(seed=0), seats) == first and _paper_attacks(PaperBot(seed=1), seats) != first


def test_the_paper_bots_serve_anchor_is_drawn_per_point_in_its_box_and_seeded():
    seats = np.arange(200)
    bot = PaperBot(seed=5)
    anchor = bot.serve_anchor(seats)
    (x0, y0), (x1, y1) = PaperBot.SERVE_BOX
    assert ((anchor[:, 0] >= x0) & (anchor[:, 0] <= x1) & (anchor[:, 1] >= y0) & (anchor[:, 1] <= y1)).all()
    assert np.ptp(anchor[:, 0]) > 1.2 and np.ptp(anchor[:, 1]) > 3.0  # spread over the box
    np.testing.assert_array_equal(bot.serve_anchor(seats), anchor)  # fixed within the point
    np.testing.assert_array_equal(PaperBot(seed=5).serve_anchor(seats), anchor)
    bot.new_points(seats[:10])
    assert not np.isclose(bot.serve_anchor(seats[:10]), anchor[:10]).any()
    np.testing.assert_array_equal(bot.serve_anchor(seats[10:]), anchor[10:])


def test_live_the_paper_bot_hits_at_most_one_exchange_per_point_and_serves_at_its_anchor(skills):
    """Against the full-rally Bot in live games: the paper's Bot touches the ball at most three
    times a point (receive, set, attack) and at most once when it serves; the serve aims at its own
    anchor while the Bot's aims at the live game's SERVE_ANCHOR."""
    batch = 16
    game, controller, _ = live_game(skills, batch, seed=11)
    seats = np.tile([0, 1], (batch, 1))  # team 0 the Bot, team 1 the paper's Bot
    paper = PaperBot(seed=2)
    players = [Bot(seed=1), paper]
    hits = np.zeros(batch, dtype=np.int64)  # the paper Bot's legal hits in each game's point
    served_by = game.serving.copy()
    per_point, bot_hits, bot_point = [], 0, np.zeros(batch, dtype=np.int64)
    view = game._observe()
    for _ in range(900):
        actions = controller.act(view, seats, players)
        on = controller.serve_on & ~controller.served
        np.testing.assert_allclose(controller.anchor[on, 0, :2], np.broadcast_to(SERVE_ANCHOR, (on.sum(), 2)))
        np.testing.assert_allclose(controller.anchor[on, 1, :2], paper.anchor[np.flatnonzero(on) * 2 + 1])
        step = game.step(actions)
        legal = step.judged.legal_hits.reshape(batch, 2, 3) > 0
        hits += legal[:, 1].sum(axis=1)
        bot_point += legal[:, 0].sum(axis=1)
        controller.observe(step, game.serving)
        for g in np.flatnonzero(step.reset):
            per_point.append((int(served_by[g]), int(hits[g])))
            bot_hits = max(bot_hits, int(bot_point[g]))
            hits[g] = bot_point[g] = 0
        served_by = np.where(step.reset, game.serving, served_by)
        view = step.view
    game.close()
    serving = [h for team, h in per_point if team == 1]
    receiving = [h for team, h in per_point if team == 0]
    assert len(per_point) >= 16 and serving and receiving
    assert max(serving) <= 1 and max(receiving) <= 3
    assert max(receiving) >= 2  # it does play its exchange
    assert bot_hits > 3  # while the full-rally Bot plays more than one possession in some point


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
    from league.store.db import open_database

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
    # the loop against its bound: physics, the rest of the collection, the update
    assert set(loop["parts"]) == {"physics", "skills_and_game", "update"} and loop["bound_steps_per_s"] > 0
    assert abs(sum(loop["parts"].values()) - 1.0) < 1e-3 and 0.0 < loop["serial_to_bound"] <= 1.0
    assert loop["overlap_steps_per_s"] > 0 and loop["collect_alone_steps_per_s"] > loop["serial_steps_per_s"]


def test_the_stage3_bench_counts_the_core_time_of_the_processes_it_collects_in():
    """`bench stage3` collects as a league refinement does, in child processes: their core time
    is in the bound (the collection's share then dwarfs what this process spends waiting)."""
    from workers.bench_hierarchy import bench_stage3

    loop = bench_stage3(batch=8, rollout_steps=120, updates=1, processes=2)
    assert loop["processes"] == 2 and loop["skill_transitions_per_update"] > 0
    assert set(loop["parts"]) == {"physics", "skills_and_game", "update"}
    assert abs(sum(loop["parts"].values()) - 1.0) < 1e-3 and loop["parts"]["skills_and_game"] > 0.2
    # the bound counts both processes' collection, so even the serial loop stays under it
    assert 0.0 < loop["serial_to_bound"] <= 1.0 and loop["overlap_to_bound"] > 0
    # overlapped twice: in even shards, then in shards cut by the stale update's measured share
    # (pinned one per core where this process may run on two), the bound on the cores it had
    assert loop["overlap_even_to_bound"] > 0 and loop["caller_share"] > 0.0
    assert sum(loop["balanced_games_per_shard"]) == 8 and loop["cores"] == len(os.sched_getaffinity(0))
