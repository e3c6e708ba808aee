"""The batched game: resets, auto-reset records, events, observations and their mirroring."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from sim.frames import mirror_quat, team_order
from sim.game import GameOptions, VolleyballGame
from sim.observations import (
    BALL_SKILL,
    BALL_SKILL_SIDE,
    HIGH_LEVEL,
    HOVER,
    SERVE,
    build_view,
    high_level_obs,
)
from sim.options import skill_obs
from sim.pettingzoo_env import VolleyballParallelEnv
from sim.referee import REASONS


@pytest.fixture(scope="module")
def game():
    g = VolleyballGame(16, seed=3, nthread=2)
    yield g
    g.close()


def test_reset_places_drones_and_ball_per_spec(game):
    game.reset(seed=11)
    q = game.sim.qpos()
    for b in range(game.batch):
        serving = game.serving[b]
        sign = np.array([1, 1, 1]) if serving == 0 else np.array([-1, -1, 1])
        server = q[b, 7 * 3 * serving : 7 * 3 * serving + 3] * sign
        assert server[0] == pytest.approx(6.0) and 1.8 <= server[2] <= 2.0
        ball = q[b, 42:45] * sign
        assert ball[0] == pytest.approx(6.0) and abs(ball[1]) <= 0.1 and 4.8 <= ball[2] <= 5.0
        receiving_sign = np.array([1, 1, 1]) if serving == 1 else np.array([-1, -1, 1])
        receiver = q[b, 7 * 3 * (1 - serving) : 7 * 3 * (1 - serving) + 3] * receiving_sign
        assert np.allclose(receiver, [4.0, 0.0, 1.0])
    assert 0 < game.serving.sum() < game.batch  # both teams serve somewhere


def test_same_seed_same_games():
    a, b = VolleyballGame(4, seed=5, nthread=1), VolleyballGame(4, seed=5, nthread=1)
    a.reset(), b.reset()
    act = np.full((4, 6, 4), 0.25)
    for _ in range(30):
        sa, sb = a.step(act), b.step(act)
    np.testing.assert_array_equal(a.sim.state, b.sim.state)
    np.testing.assert_array_equal(sa.judged.reason, sb.judged.reason)


def test_auto_reset_keeps_records_right_over_many_points():
    game = VolleyballGame(8, seed=0, nthread=2)
    game.reset()
    rng = np.random.default_rng(0)
    hover = game.spec.drone.hover_action
    records, ended = [], 0
    for _ in range(300):
        step = game.step(np.clip(hover + 0.08 * rng.standard_normal((8, 6, 4)), -1, 1))
        assert len(step.records) == int(step.done.sum())
        ended += int(step.done.sum())
        records += step.records
        # a reset game starts its new point: serve phase, nothing touched, clock at zero
        reset = np.flatnonzero(step.reset)
        assert (game.referee.steps[reset] == 0).all() and game.referee.in_serve[reset].all()
        assert not game.referee.touched[reset].any()
    game.close()
    assert ended == len(records) >= 20
    for r in records:
        assert r.reason in REASONS
        assert 0 < r.time_s <= 15.0
        if r.draw:
            assert r.team is None
        else:
            assert r.winner == 1 - r.team
            if r.drone is not None:
                assert r.drone // 3 == r.team


def test_events_fire_on_hits_crossings_and_resets(game):
    game.reset(seed=2)
    hover = game.spec.drone.hover_action
    saw_hit = saw_reset = False
    for _ in range(120):
        step = game.step(np.full((game.batch, 6, 4), hover))
        assert (step.events == (step.reset | step.crossed | (step.hits > 0).any(axis=1))).all()
        saw_hit |= bool((step.hits > 0).any())
        saw_reset |= bool(step.reset.any())
    assert saw_hit and saw_reset  # the ball falls on the server's racket; points end


def test_observation_dims_and_layouts(game):
    view = game.reset(seed=4)
    hl = high_level_obs(view)
    assert hl.shape == (game.batch, 2, HIGH_LEVEL)
    b = 0
    serving = game.serving[b]
    # ball position in the serving team's own frame is near (6, 0, 4.9)
    assert hl[b, serving, 78:81] == pytest.approx([6.0, 0.0, 4.9], abs=0.11)
    assert hl[b, serving, 90:92].tolist() == [0.0, 1.0]  # own FirstPass: not touched
    assert hl[b, serving, 96:98].tolist() == [1.0, 0.0]  # the ball is in its own half
    assert hl[b, serving, 98:100].tolist() == [1.0, 0.0]  # serve phase
    assert hl[b, 1 - serving, 96:98].tolist() == [0.0, 1.0]
    rows = np.arange(game.batch)
    team = game.serving
    slot = np.zeros(game.batch, dtype=int)
    obs = skill_obs("receive", view, rows, team, slot)
    assert obs.shape == (game.batch, BALL_SKILL)
    np.testing.assert_allclose(obs[:, 26:29], obs[:, 23:26] - obs[:, 0:3])  # ball minus drone
    assert (obs[:, 32:34] == [1.0, 0.0]).all()  # the server may hit
    assert skill_obs("attack", view, rows, team, slot, side=np.zeros(game.batch, int)).shape[1] == BALL_SKILL_SIDE
    assert skill_obs("serve", view, rows, team, slot).shape[1] == SERVE
    target = np.tile([4.5, 0.0, 2.0], (game.batch, 1))
    h = skill_obs("serve_hover", view, rows, team, slot, target=target)
    assert h.shape == (game.batch, HOVER)
    np.testing.assert_allclose(h[:, :3], target - view.drones[rows, team, 0, :3])
    # quaternion w >= 0, unit heading and up vectors, throttles at hover
    d = view.drones
    assert (d[..., 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(d[..., 16:19], axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(d[..., 19:23], 2 * np.sqrt((game.spec.drone.hover_action + 1) / 2) - 1, atol=1e-9)


def test_mirroring_is_one_function_and_symmetric(game):
    """A state and its 180-degree rotation with teams swapped look the same to the swapped teams."""
    game.reset(seed=9)
    for _ in range(10):
        game.step(np.full((game.batch, 6, 4), 0.3))
    q, v, act = game.sim.qpos().copy(), game.sim.qvel().copy(), game.sim.act().copy()
    ref = game.referee
    view = build_view(q, v, act, ref.turn, ref.touched, ref.ball_side, ref.in_serve, 6)
    # the mirrored world: rotate every body by pi about z and swap the teams' drones
    order = team_order(1)  # 3, 4, 5, 0, 1, 2
    mq, mv = q.copy(), v.copy()
    for i in range(6):
        src = order[i]
        mq[:, 7 * i : 7 * i + 3] = q[:, 7 * src : 7 * src + 3] * [-1, -1, 1]
        mq[:, 7 * i + 3 : 7 * i + 7] = mirror_quat(q[:, 7 * src + 3 : 7 * src + 7])
        mv[:, 6 * i : 6 * i + 3] = v[:, 6 * src : 6 * src + 3] * [-1, -1, 1]
        mv[:, 6 * i + 3 : 6 * i + 6] = v[:, 6 * src + 3 : 6 * src + 6]  # body-frame rates are unchanged
    mq[:, 42:45] = q[:, 42:45] * [-1, -1, 1]
    mv[:, 36:39] = v[:, 36:39] * [-1, -1, 1]
    mact = act.reshape(-1, 6, 4)[:, order].reshape(act.shape)
    mirrored = build_view(mq, mv, mact, 1 - ref.turn, ref.touched[:, order], 1 - ref.ball_side, ref.in_serve, 6)
    np.testing.assert_allclose(high_level_obs(mirrored)[:, ::-1], high_level_obs(view), atol=1e-9)
    np.testing.assert_allclose(mirrored.drones[:, ::-1], view.drones, atol=1e-9)


def test_observation_latency_delays_the_views():
    game = VolleyballGame(2, seed=1, nthread=1, options=GameOptions(obs_latency=2))
    first = game.reset()
    act = np.full((2, 6, 4), 0.6)
    views = [game.step(act).view for _ in range(4)]
    np.testing.assert_array_equal(views[0].drones, first.drones)  # after 1 step: still the start
    assert not np.array_equal(views[3].drones, views[2].drones)
    live = VolleyballGame(2, seed=1, nthread=1)
    live.reset()
    live_views = [live.step(act).view for _ in range(4)]
    np.testing.assert_allclose(views[3].drones, live_views[1].drones)


def test_domain_randomisation_varies_restitution_per_world():
    game = VolleyballGame(4, seed=1, nthread=1, options=GameOptions(restitution_range=(0.6, 0.9)))
    dampings = {float(m.pair_solref[0, 1]) for m in game.sim.models} | {
        float(m.pair_solref[p, 1]) for m in game.sim.models for p in range(m.npair)}
    assert len(dampings) > 4


def test_pettingzoo_parallel_api():
    parallel_api_test(VolleyballParallelEnv(), num_cycles=100)
