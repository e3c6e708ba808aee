"""Stage I tasks, world side: reward terms on constructed states, success tests, Gymnasium API."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sim.errors import UserError
from sim.gym_env import SkillEnv
from sim.tasks import GoTo, Serve, ServeHover, hover_reward, predicted_landing, record_hit_bank


def hover_policy(obs):
    return np.full((obs.shape[0], 4), 0.242)


def test_hover_reward_terms_follow_the_spec():
    # at the post, level and still: r_pose = 1, r_up = 1, r_spin = 1 -> 3 * (1 + 1 * 2) = 9
    assert hover_reward(np.array([0.0]), np.array([1.0]), np.array([0.0]), 3.0)[0] == pytest.approx(9.0)
    # 1 m away, upside down, spinning at 1 rad/s: r_pose = 1/2.44, r_up = 0, r_spin = 1/2
    value = hover_reward(np.array([1.0]), np.array([-1.0]), np.array([1.0]), 3.0)[0]
    assert value == pytest.approx(3 * (1 / 2.44) * (1 + 0.5))


def test_predicted_landing_is_ballistic():
    pos = np.array([[0.0, 0.0, 5.0 + 0.1]])
    vel = np.array([[2.0, -1.0, 0.0]])
    t = np.sqrt(2 * 5.0 / 9.81)
    np.testing.assert_allclose(predicted_landing(pos, vel, 0.1), [[2.0 * t, -1.0 * t]])


def _serve_terms(task, ball_pos, ball_vel, hit):
    q, v = task.sim.qpos(), task.sim.qvel()
    q[:, 7:10], v[:, 6:9] = ball_pos, ball_vel
    task.hit[:] = hit
    states = np.repeat(task.sim.state[:, None], task.sim.substeps, axis=1)
    sensors = np.zeros((task.batch, task.sim.substeps, task.sim.model.nsensordata))
    return task.judge(states, sensors)


def test_serve_after_hit_term_pays_for_the_predicted_landing_not_the_ball_position():
    task = Serve(2, seed=0, nthread=1)
    task.anchor[:] = [-5.0, 0.0]
    # both balls are 8 m from the anchor now; only the first one is flying to it
    t_fall = np.sqrt(2 * 2.9 / 9.81)
    terms, _, _ = _serve_terms(task, np.array([[3.0, 0.0, 3.0], [3.0, 0.0, 3.0]]),
                               np.array([[-8.0 / t_fall, 0.0, 0.0], [8.0 / t_fall, 0.0, 0.0]]), hit=True)
    assert terms["anchor"][0] == pytest.approx(1.0, rel=1e-6)  # terms are unweighted: Serve weighs anchor 16
    assert terms["anchor"][1] < 0.2 / 16.0
    assert terms["dist_to_ball"].tolist() == [0.0, 0.0]  # a before-hit term, off after the hit
    task.close()


def test_serve_before_hit_terms():
    task = Serve(1, seed=0, nthread=1)
    q = task.sim.qpos()
    q[0, 0:3] = [3.5, 0.0, 3.5]  # too close to the net (x < 4) and too high (z > 3)
    drone = q[0, 0:3].copy()
    terms, _, _ = _serve_terms(task, drone + [0.0, 0.0, 1.0], np.zeros((1, 3)), hit=False)
    assert terms["dist_to_ball"][0] == pytest.approx(1.0 / 2.0)  # unweighted (0.16 in the reward)
    assert terms["near_net"][0] == 1.0  # weighed -150
    assert terms["altitude"][0] == pytest.approx(0.5)  # 0.5 m above the bound, weighed -1
    assert terms["anchor"][0] == 0.0
    reward = task.weigh(terms)[0]
    assert reward == pytest.approx(0.16 / 2.0 - 150.0 - 0.5 + sum(
        task.weights[k] * terms[k][0] for k in terms if k not in ("dist_to_ball", "near_net", "altitude")))
    task.close()


def test_unknown_reward_weight_is_named():
    with pytest.raises(UserError, match="hover_bonus"):
        GoTo(1, weights={"hover_bonus": 1.0})


def test_goto_success_needs_the_target_at_the_end():
    task = GoTo(2, seed=0, nthread=1)
    task.target[:] = task.drone_state()[:, :3]  # the target where the drones start
    task.target[1, 2] += 1.0  # the second one 1 m above its start
    # held still at hover: the drones stay put (a tiny tilt noise drifts a little in 4 s)
    q = task.sim.qpos()
    q[:, 3:7] = [1, 0, 0, 0]
    task.sim.qvel()[:] = 0.0
    done_success = None
    for _ in range(task.max_steps):
        step = task.step(np.full((2, 4), task.hover))
        if step.done.any():
            done_success = step.success.copy()
            break
    assert step.done.all() and step.timeout.all()
    assert done_success.tolist() == [True, False]
    task.close()


def test_serve_hover_chains_from_a_bank_of_post_hit_states():
    bank = record_hit_bank(Serve, hover_policy, 8, seed=1, batch=8)
    assert len(bank) == 8
    task = ServeHover(4, seed=0, nthread=1, partners={"serve": hover_policy}, bank_size=8)
    ball_z = task.sim.qpos()[:, 9]
    drone_z = task.sim.qpos()[:, 2]
    # each episode starts at the serve's hit: the ball on (or just above) the racket
    assert (np.abs(ball_z - drone_z - 0.175) < 0.05).all()
    assert task.target.tolist() == [[4.5, 0.0, 2.0]] * 4
    task.close()
    with pytest.raises(UserError, match="missing"):
        ServeHover(1)


@pytest.mark.parametrize("skill", ["goto", "serve", "serve_hover"])
def test_gymnasium_env_check(skill):
    env = SkillEnv(skill, partners={"serve": hover_policy})
    check_env(env, skip_render_check=True)
    env.close()


def test_serve_policy_stops_acting_at_its_hit():
    task = Serve(2, seed=0, nthread=1)
    task.hit[:] = [True, False]
    full = task.actions_for(np.full((2, 4), -1.0))
    assert (full[1, 0] == -1.0).all()  # before its hit the policy flies the drone
    assert full[0, 0].mean() > 0.0  # after it a position controller holds it up (hover is +0.242)
    task.close()


def test_predicted_crossing_on_the_way_down_and_short_of_the_height():
    from sim.tasks import predicted_crossing

    pos, vel = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]]), np.array([[1.0, 0.0, 5.0], [1.0, 0.0, 1.0]])
    xy, reaches = predicted_crossing(pos, vel, 3.0)
    t = (5.0 + np.sqrt(25.0 - 2 * 9.81 * 1.0)) / 9.81  # the later root: on the way down
    assert reaches.tolist() == [True, False]
    assert xy[0, 0] == pytest.approx(t) and xy[1, 0] == pytest.approx(1.0 / 9.81)  # apex of the short one


def shipped_partners(task_cls):
    from workers import checkpoint
    from workers.policy import FrozenSkill

    return {name: FrozenSkill(checkpoint.load(checkpoint.shipped_checkpoint(name), skill=name)[0])
            for name in task_cls.chained}


def test_set_starts_from_the_frozen_receives_that_come_down_near_the_setter_zone():
    """Policy chaining: the balls are the shipped Receive's, just clear of its racket (its success
    test: down through 2.2 m within 1 m of the setter zone), the setter around its post."""
    from sim.tasks import Receive, Set, predicted_crossing

    task = Set(200, seed=2, nthread=1, partners=shipped_partners(Set), bank_size=64)
    ball, vel = task.ball()
    xy, reaches = predicted_crossing(ball, vel, Receive.TARGET_HEIGHT)
    assert reaches.mean() > 0.9 and (vel[:, 2] > 0).mean() > 0.9  # rising, just after the receive
    miss = np.linalg.norm(xy - Receive.TARGET, axis=1)
    assert np.median(miss) < 0.5
    assert len(np.unique(ball[:, 0])) > 30  # drawn from the bank, not one ball
    setter = task.sim.qpos()[:, :3]
    assert (np.abs(setter - [2.0, -2.0, 1.8]) <= 0.2 + 1e-9).all()
    assert (task.referee.turn == 0).all() and not task.referee.touched.any()
    task.close()


def test_set_after_hit_terms_measure_the_descent_through_3_6_m():
    from sim.tasks import Set

    task = Set(2, seed=0, nthread=1, weights={"anchor": 10.0, "anchor_wide": 10.0}, partners=shipped_partners(Set),
               bank_size=16)
    q, v = task.sim.qpos(), task.sim.qvel()
    # both balls rise from (1.5, -1.5, 2.5) at 7 m/s; one drifts toward the attack zone
    t_up = (7.0 + np.sqrt(49.0 - 2 * 9.81 * (3.6 - 2.5))) / 9.81
    q[:, 7:10] = [1.5, -1.5, 2.5]
    v[:, 6:9] = [[0.0, 3.0 / t_up, 7.0], [0.0, -3.0 / t_up, 7.0]]
    task.hit[:] = True
    task.peak[:] = 2.5
    states = np.repeat(task.sim.state[:, None], task.sim.substeps, axis=1)
    sensors = np.zeros((2, task.sim.substeps, task.sim.model.nsensordata))
    terms, done, success = task.judge(states, sensors)
    assert terms["anchor"][0] == pytest.approx(1.0, rel=1e-6) and terms["anchor"][1] < 0.05  # unweighted
    assert terms["anchor_wide"][0] == pytest.approx(1.0, rel=1e-6)
    assert task.weigh(terms)[0] >= 20.0 - 1e-6  # each weighed 10
    assert not done.any()
    task.close()


def test_receive_world_mirrors_the_frozen_serve_to_the_other_side_and_holds_the_server():
    from sim.tasks import Receive

    task = Receive(4, seed=0, nthread=1, partners={"serve": hover_policy}, bank_size=8)
    q = task.sim.qpos()
    assert (q[:, 0] < -5.5).all() and (q[:, 14] < -5.0).all()  # server and ball on team 1's side
    assert (q[:, 7] > 3.5).all()  # the receiver at its start, team 0's side
    assert task.referee.turn.tolist() == [1] * 4 and task.referee.touched[:, 0].all()
    # the ball is clear of the server's racket: nothing counts as a second touch
    start = task.sim.qpos()[:, 0:3].copy()
    running = np.ones(4, dtype=bool)
    for _ in range(25):
        step = task.step(np.full((4, 4), task.hover))
        assert "out_of_turn" not in step.failure
        running &= ~step.done
    assert running.any()
    drift = np.abs(task.sim.qpos()[running, 0:3] - start[running]).max()
    assert drift < 0.3  # held where it served
    task.close()


def test_each_hover_is_one_declaration_chained_behind_its_skill():
    from sim.tasks import ReceiveHover, SetHover

    assert ServeHover.chained == ("serve",) and ServeHover.declaration.post == (4.5, 0.0, 2.0)
    assert ReceiveHover.chained == ("receive", "serve") and ReceiveHover.declaration.post == (4.5, 0.0, 1.5)
    assert ReceiveHover.trained == 1 and ReceiveHover.teams == (1, 0)
    assert SetHover.chained == ("set", "receive", "serve") and SetHover.declaration.post == (1.5, -2.0, 1.0)


def test_a_frozen_skill_that_never_hits_is_a_clear_error():
    never = lambda obs: np.full((obs.shape[0], 4), -1.0)  # noqa: E731 - motors off: it drops away
    with pytest.raises(UserError, match="never hit the ball"):
        record_hit_bank(Serve, never, 8, batch=4, max_episodes=1)
