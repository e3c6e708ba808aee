"""Receive, Set, Attack, Pass and the rally chain, world side: the racket plan, constructed states,
chaining by bank, success tests. Frozen partners here are scripted where they can be: a position
controller that chases the ball (it hits it often enough to fill a bank), and a hover; the serve
that starts every chain is the shipped one."""

import numpy as np
import pytest

from sim.chain import DefenceChain, RallyChain, run_chain
from sim.control import PositionController
from sim.errors import UserError
from sim.spec import WorldSpec
from sim.tasks import GRAVITY, Attack, AttackHover, Pass, PassHover, Set, predicted_crossing, predicted_landing

CONTROLLER = PositionController(WorldSpec().drone)


def chase(obs):
    """A scripted 'skill': stay at its height and fly to where the ball comes down to its racket."""
    state, ball, vel = obs[:, :23], obs[:, 23:26], obs[:, 29:32]
    xy, _ = predicted_crossing(ball, vel, state[:, 2] + 0.2)
    target = np.concatenate([xy, state[:, 2:3]], -1)
    return CONTROLLER(state[:, :3], state[:, 3:7], state[:, 7:10], state[:, 10:13], target,
                      yaw=np.arctan2(state[:, 14], state[:, 13]))


def hover(obs):
    return np.full((obs.shape[0], 4), 0.242)


def shipped(name):
    from workers import checkpoint
    from workers.policy import FrozenSkill

    return FrozenSkill(checkpoint.load(checkpoint.shipped_checkpoint(name), skill=name)[0])


def set_task(batch, **kwargs):
    """A Set chained after the shipped serve and receive (small bank)."""
    return Set(batch, seed=kwargs.pop("seed", 0), nthread=1, partners={name: shipped(name) for name in Set.chained},
               bank_size=16, **kwargs)


def quat_turning_z_to(n):
    axis = np.cross([0.0, 0.0, 1.0], n)
    angle = np.arctan2(np.linalg.norm(axis), n[2])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)])


def test_a_still_racket_turned_to_the_plan_normal_deflects_the_ball_along_it():
    """racket_plan's normal is what a frictionless bounce needs: the ball's change of velocity
    through the contact lies along it (here within a few degrees, for six incoming balls)."""
    incoming = np.array([[-1.8, -0.9, -5.0], [-2.5, 0.0, -4.0], [0.3, 0.0, -6.0], [1.0, 1.0, -5.0],
                         [-1.0, -2.0, -3.0], [0.2, 0.0, -8.0]])
    count = len(incoming)
    task = set_task(count)
    qpos, qvel, act = task.blank(count)
    drone = np.array([2.0, -2.0, 1.8])
    d = task.spec.drone
    height = drone[2] + d.racket_z + d.racket_half_height + task.spec.ball.radius
    normals = []
    tau = 0.06  # the ball reaches the racket 60 ms after the start
    for i, v_in in enumerate(incoming):
        v0 = v_in + [0.0, 0.0, GRAVITY * tau]
        p0 = np.array([*drone[:2], height]) - v0 * tau - [0.0, 0.0, -0.5 * GRAVITY * tau**2]
        qpos[i, 7:10], qvel[i, 6:9], qpos[i, 0:3] = p0, v0, drone
        state = np.zeros((1, 23))
        state[0, :3] = drone
        miss, normal, _ = task.racket_plan(state, p0[None], v0[None])
        assert miss[0] == pytest.approx(0.0, abs=1e-9)  # the ball comes down onto the racket centre
        normals.append(normal[0])
        qpos[i, 3:7] = quat_turning_z_to(normal[0])
    task.sim.set_states(np.arange(count), task.sim.make_states(qpos, qvel, act))
    before, v_first, v_last = task.ball()[1].copy(), np.full((count, 3), np.nan), np.full((count, 3), np.nan)
    touching, left = np.zeros(count, dtype=bool), np.zeros(count, dtype=bool)
    for _ in range(20):
        task.sim.step(np.full((count, task.n, 4), task.hover))
        contact = (task.sim.last_sensors[:, :, task.sim.layout.ball_racket.start] > 0).any(axis=1)
        vel = task.ball()[1]
        began = contact & ~touching & np.isnan(v_first[:, 0])
        v_first[began] = before[began]
        ended = ~contact & touching & ~left
        v_last[ended] = vel[ended]
        left |= ended
        touching = contact | (touching & ~ended)
        before = vel.copy()
    assert left.all()
    change = v_last - v_first
    change /= np.linalg.norm(change, axis=1, keepdims=True)
    angles = np.degrees(np.arccos(np.clip(np.einsum("bi,bi->b", change, np.array(normals)), -1, 1)))
    assert (angles < 5.0).all(), angles
    task.close()


def test_intercept_and_aim_pay_for_being_under_the_ball_with_the_racket_turned():
    task = set_task(3, weights={"intercept": 1.0, "aim": 1.0})
    q, v = task.sim.qpos(), task.sim.qvel()
    q[:, 7:10], v[:, 6:9] = [2.0, -2.0, 2.6], [0.0, 0.0, -3.0]  # straight down onto (2, -2)
    q[:, 0:3] = [[2.0, -2.0, 1.8], [2.0, -2.0, 1.8], [2.6, -2.0, 1.8]]
    state = task.drone_state()
    _, normal, _ = task.racket_plan(state, *task.ball())
    q[0, 3:7] = quat_turning_z_to(normal[0])  # world 0: under the ball, turned; 1: upright; 2: 0.6 m off
    q[1:, 3:7] = [1.0, 0.0, 0.0, 0.0]
    states = np.repeat(task.sim.state[:, None], task.sim.substeps, axis=1)
    sensors = np.zeros((3, task.sim.substeps, task.sim.model.nsensordata))
    terms, _, _ = task.judge(states, sensors)
    assert terms["intercept"][0] == pytest.approx(1.0) and terms["intercept"][1] == pytest.approx(1.0)
    assert terms["intercept"][2] < 0.3
    assert terms["aim"][0] > terms["aim"][1] > 0.0
    task.close()


def attack_task(batch=8):
    partners = {"set": chase, "receive": shipped("receive"), "serve": shipped("serve")}
    return Attack(batch, seed=0, nthread=1, partners=partners, bank_size=16)


def test_attack_starts_after_the_set_with_the_setter_held_and_observes_its_side():
    task = attack_task()
    obs = task.observe()
    assert obs.shape == (8, Attack.obs_dim) == (8, 36)
    assert np.array_equal(obs[:, -2:], np.eye(2)[task.side])
    assert task.referee.touched[:, 0].all() and not task.referee.touched[:, 1].any()
    assert (task.referee.turn == 0).all()
    assert (task.sim.qpos()[:, 8] > 1.0).all()  # the attacker at its start, on the right (y ~ 1.5)
    task.close()


def test_attack_succeeds_only_on_the_requested_side():
    task = attack_task(4)
    task.side[:] = [1, 0, 1, 0]  # right, left, right, left
    q, v = task.sim.qpos(), task.sim.qvel()
    q[:, 14:17] = [[-5.0, 2.0, 0.6], [-5.0, 2.0, 0.6], [-5.0, -2.0, 0.6], [-5.0, -2.0, 0.6]]
    v[:, 12:15] = [0.0, 0.0, -3.0]
    task.hit[:] = True
    task.referee.set_state(np.arange(4), turn=np.ones(4, dtype=np.int64), touched=np.zeros((4, 2), dtype=bool),
                           last_team=np.zeros(4, dtype=np.int64), ball_x=q[:, 14])
    names, successes = {}, {}
    for _ in range(30):
        step = task.step(np.full((4, 4), task.hover))
        for world, name in zip(np.flatnonzero(step.done), step.failure, strict=True):
            names.setdefault(world, name)
            successes.setdefault(world, bool(step.success[world]))
        if len(names) == 4:
            break
    assert names == {0: "success", 1: "wrong_side", 2: "wrong_side", 3: "success"}
    assert successes == {0: True, 1: False, 2: False, 3: True}
    task.close()


def test_attack_after_hit_quality_is_paid_once_on_the_predicted_landing():
    task = attack_task(2)
    task.side[:] = 1  # right: (-5, 2)
    q, v = task.sim.qpos(), task.sim.qvel()
    q[:, 14:17] = [1.5, 1.5, 3.6]
    flight = 0.9  # reaches the ground at the anchor (world 0) or 4 m short (world 1)
    for world, anchor in enumerate(([-5.0, 2.0], [-1.0, 2.0])):
        vz = (0.1 - 3.6 + 0.5 * GRAVITY * flight**2) / flight
        v[world, 12:15] = [(anchor[0] - 1.5) / flight, (anchor[1] - 1.5) / flight, vz]
    task.hit[:] = True
    task._first_after[:] = True
    states = np.repeat(task.sim.state[:, None], task.sim.substeps, axis=1)
    sensors = np.zeros((2, task.sim.substeps, task.sim.model.nsensordata))
    terms, _, _ = task.judge(states, sensors)
    assert terms["quality"][0] == pytest.approx(1.0, rel=1e-3)  # terms are unweighted
    assert terms["quality"][1] < 0.1
    assert terms["toward"].tolist() == [1.0, 1.0]
    terms, _, _ = task.judge(states, sensors)  # the next step pays nothing more
    assert terms["quality"].sum() == 0.0
    task.close()


def test_pass_plays_against_the_mirrored_set_and_attack_and_sees_their_side():
    """With the shipped skills (a scripted attacker does not reach a scripted set)."""
    partners = {name: shipped(name) for name in Pass.chained}
    task = Pass(6, seed=0, nthread=1, partners=partners, bank_size=16)
    q = task.sim.qpos()
    assert (q[:, 0] < 0).all() and (q[:, 7] < 0).all()  # the other team's setter and attacker
    assert (q[:, 14] > 3.0).all()  # the passer near (4, 0, 1)
    assert (q[:, 21] < 0).all() and (task.sim.qvel()[:, 18] > 0).all()  # just hit, flying towards us
    obs = task.observe()
    assert obs.shape == (6, 36)
    assert (obs[:, -2:].sum(axis=1) == 1.0).all()  # a one-hot side flag from the attack's bank
    assert task.referee.touched[:, :2].all() and (task.referee.turn == 1).all()
    task.close()


def test_attack_and_pass_hovers_chain_behind_their_skills():
    assert Set.chained == ("receive", "serve")
    assert AttackHover.chained == ("attack", "set", "receive", "serve")
    assert AttackHover.declaration.post == (1.5, 0.0, 2.5)
    assert AttackHover.trained == 1 and AttackHover.teams == (0, 0)
    assert PassHover.chained == ("pass", "attack", "set", "receive", "serve")
    assert PassHover.declaration.post == (4.5, 0.0, 1.5)
    assert PassHover.trained == 2


def test_the_rally_chain_names_the_skills_it_lacks():
    with pytest.raises(UserError, match="missing"):
        RallyChain(2, {"serve": chase})


def test_rally_chain_counts_each_link_given_the_previous_one():
    """The shipped serve, scripted others: the counts hang together (the rates are eval chain's)."""
    policies = {name: (hover if name.endswith("hover") else chase) for name in RallyChain.skills()}
    policies["serve"] = shipped("serve")
    result = run_chain(policies, 24, seed=0, nthread=1, bank_size=32).summary()
    assert result["episodes"] == 24 and sum(result["endings"].values()) == 24
    links = result["links"]
    assert list(links) == ["receive", "set", "attack"] and links["receive"]["given_previous"] == 24
    for earlier, later in zip(list(links), list(links)[1:], strict=False):
        assert links[later]["given_previous"] == links[earlier]["succeeded"]
        assert links[later]["succeeded"] <= links[later]["given_previous"]
    assert links["receive"]["played"] > 0  # the chasing receiver reaches the serve
    assert result["whole_chain_rate"] == links["attack"]["succeeded"] / 24


def test_the_defence_chain_starts_after_the_other_teams_attack_with_our_pass():
    """The other team's shipped set and attack (and the receive and serve they chain), our drones
    scripted: the passer sees the attack's side flag; the counts hang together."""
    assert DefenceChain.links() == ("pass", "set", "attack")
    assert DefenceChain.skills() == ("attack", "set", "receive", "serve", "pass", "pass_hover", "set_hover",
                                     "attack_hover")
    policies = {name: shipped(name) for name in Attack.chained + ("attack",)}
    seen = []

    def passer(obs):
        seen.append(obs.shape[1])
        return chase(obs)

    policies.update({"pass": passer, "pass_hover": hover, "set_hover": hover, "attack_hover": hover})
    chain = DefenceChain(8, policies, seed=0, nthread=1, bank_size=16)
    q = chain.sim.qpos()
    assert (q[:, 0] < 0).all() and (q[:, 7] < 0).all() and (q[:, 14] > 3.0).all()  # their setter, attacker; our passer
    assert (chain.flag.sum(axis=1) == 1.0).all() and chain.referee.touched[:, :2].all()
    chain.step_chain()
    assert seen == [Pass.obs_dim]  # 36: the ball-skill observation and the side flag
    chain.close()
    result = run_chain(policies, 12, seed=0, nthread=1, bank_size=16, opening="attack").summary()
    links = result["links"]
    assert list(links) == ["pass", "set", "attack"] and links["pass"]["given_previous"] == 12
    assert links["set"]["given_previous"] == links["pass"]["succeeded"]
    assert sum(result["endings"].values()) == 12


def place_on_plan(task, drone_index, ball_index, height, lead=0.08):
    """Puts the trained drone where and how its racket plan says, `lead` s before the ball reaches
    `height`, moving along the plan's normal at the plan's speed."""
    count = task.batch
    q, v = task.sim.qpos(), task.sim.qvel()
    ball, vel = task.ball()
    xy, _ = predicted_crossing(ball, vel, height)
    disc = vel[:, 2] ** 2 + 2 * GRAVITY * (ball[:, 2] - height)
    t = (vel[:, 2] + np.sqrt(disc)) / GRAVITY - lead
    ball = ball + vel * t[:, None] - np.outer(0.5 * GRAVITY * t**2, [0, 0, 1])
    vel = vel - np.outer(GRAVITY * t, [0, 0, 1])
    b, d = 7 * ball_index, 6 * ball_index
    q[:, b : b + 3], v[:, d : d + 3] = ball, vel
    drone = task.spec.drone
    face = drone.racket_z + drone.racket_half_height + task.spec.ball.radius
    for i in range(count):
        state = np.zeros((1, 23))
        state[0, :3] = [*xy[i], height - face]
        _, normal, push = task.racket_plan(state, ball[i : i + 1], vel[i : i + 1], np.array([i]))
        p, r = 7 * drone_index, 6 * drone_index
        q[i, p : p + 3] = np.array([*xy[i], height]) - face * normal[0] - push[0] * normal[0] * lead
        q[i, p + 3 : p + 7] = quat_turning_z_to(normal[0])
        v[i, r : r + 3], v[i, r + 3 : r + 6] = push[0] * normal[0], 0.0


def execute_plan(task, drone_index, ball_index, height, lead=0.08):
    """`place_on_plan`, then hovers (the task holds the drone after its hit). Returns the failures."""
    place_on_plan(task, drone_index, ball_index, height, lead)
    count = task.batch
    failures = {}
    finished = np.zeros(count, dtype=bool)
    for _ in range(task.max_steps):
        step = task.step(np.full((count, 4), task.hover))
        for world, name in zip(np.flatnonzero(step.done), step.failure, strict=True):
            if not finished[world]:
                finished[world] = True
                failures[name] = failures.get(name, 0) + 1
        if finished.all():
            break
    return failures


def test_an_exactly_executed_racket_plan_sets_the_pass():
    """The plan is a complete recipe: a setter placed on it, moving as it says, succeeds."""
    task = set_task(20, seed=3)
    assert execute_plan(task, 0, 1, 2.0) == {"success": 20}
    task.close()


def test_an_exactly_executed_racket_plan_spikes_the_set_to_the_requested_side():
    """Attack's plan, per world (each asks for its own side), after the shipped set: the spiked
    ball flies to the requested side's anchor (the drone itself is left to its momentum here)."""
    task = Attack(20, seed=3, nthread=1, partners={name: shipped(name) for name in Attack.chained}, bank_size=32)
    assert set(task.side) == {0, 1}
    place_on_plan(task, 1, 2, Attack.HIT_HEIGHT)
    landing = np.full((20, 2), np.nan)
    for _ in range(15):  # the drone, tilted ~50 degrees and moving at ~2 m/s, then crosses the net
        task.step(np.full((20, 4), task.hover))
        ball, vel = task.ball()
        clear = task.hit & (task.sim.last_sensors[:, :, task.sim.layout.ball_racket.start + 1] == 0).all(axis=1)
        new = clear & np.isnan(landing[:, 0])
        landing[new] = predicted_landing(ball[new], vel[new], task.spec.ball.radius)
    assert np.isfinite(landing).all()  # every placed attacker hit the set
    anchors = Attack.ANCHORS[task.side]
    assert (np.sign(landing[:, 1]) == np.sign(anchors[:, 1])).all() and (landing[:, 0] < -1.0).all()
    # measured 0.82 m: at ~50 degrees of tilt the ball meets the racket off its centre, which the
    # plan's point contact does not model (the trained attack lands 0.11 m from its anchor)
    assert np.median(np.linalg.norm(landing - anchors, axis=1)) < 1.0, landing
    task.close()


def test_an_exactly_executed_racket_plan_receives_the_serve_with_a_still_racket():
    from sim.tasks import Receive

    task = Receive(20, seed=3, nthread=1, partners={"serve": shipped("serve")}, bank_size=64)
    failures = execute_plan(task, 1, 2, 1.5)
    assert failures.get("success", 0) >= 18, failures  # frame contacts under the racket are part of the hit
    task.close()


def test_receive_hover_starts_from_the_frozen_receive_hits():
    from sim.tasks import ReceiveHover

    task = ReceiveHover(4, seed=0, nthread=1, partners={"serve": shipped("serve"), "receive": chase}, bank_size=8)
    assert task.observe().shape == (4, 26)
    assert (task.sim.qpos()[:, 7] > 2.0).all()  # the receiver, on our side where it met the serve
    task.close()
