"""The MuJoCo world: physics checks against docs/numbers.md (real MuJoCo, small batches)."""

import math

import mujoco
import numpy as np
import pytest

from sim.batch import BatchSim
from sim.calibrate import hover_error, measure_bounce, parked_rows, tunnelling
from sim.errors import UserError
from sim.spec import Drone, WorldSpec
from sim.world import build_model, export_mjcf, layout_of


def test_hover_command_holds_altitude_for_two_seconds():
    # The PRT hover command a = +0.242 on every rotor, with the motor lag in steady state.
    assert Drone().hover_action == pytest.approx(0.242, abs=5e-4)
    assert hover_error(seconds=2.0) < 0.02


def test_hover_command_from_a_slight_tilt_does_not_fall_away_in_half_a_second():
    sim = BatchSim(1, nthread=1)
    rows = parked_rows(sim)
    rows[0, sim.offsets["qpos"].start + 3 : sim.offsets["qpos"].start + 7] = [math.cos(0.02), math.sin(0.02), 0, 0]
    sim.set_states(slice(None), rows)
    for _ in range(25):
        sim.step(np.full((1, 6, 4), sim.spec.drone.hover_action))
    assert abs(sim.qpos()[0, 2] - 2.0) < 0.05


def test_motor_step_response_follows_the_time_constant():
    sim = BatchSim(1, nthread=1)
    rows = parked_rows(sim)
    rows[:, sim.offsets["act"]] = 0.0
    sim.set_states(slice(None), rows)
    out = sim.step_ctrl(np.ones((1, sim.model.nu)))
    act = sim.act(out.states)[0, :, 0]  # (substeps,)
    t = sim.spec.physics.dt * np.arange(1, sim.substeps + 1)
    expected = 1.0 - np.exp(-t / sim.spec.drone.motor_tau)
    np.testing.assert_allclose(act, expected, atol=1e-6)
    # the time constant does not depend on the physics step: same value at t = 20 ms with dt 4 ms
    assert act[-1] == pytest.approx(1 - math.exp(-0.02 / 0.0356), abs=1e-6)


@pytest.mark.parametrize("target", ["racket", "ground"])
def test_restitution_is_0_8_at_three_speeds(target):
    bounces = measure_bounce(target, speeds=(2.0, 6.0, 12.0), phases=4)
    for b in bounces:
        assert b.contacts == 4, b
        assert abs(b.e_mean - 0.8) <= 0.05, b
        assert b.e_min >= 0.75 and b.e_max <= 0.85, b


def test_no_tunnelling_at_15_m_s_into_racket_and_net():
    assert tunnelling(15.0) == {"racket": True, "net": True}


def _sensor_names(model):
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, i) for i in range(model.nsensor)]


@pytest.mark.parametrize(
    "case, expect",
    [
        ("racket", {"ball_racket2"}),
        ("body", {"ball_body2"}),
        ("net", {"ball_net"}),
        ("ground", {"ball_ground"}),
        ("drone_ground", {"drone_ground2"}),
    ],
)
def test_each_contact_sensor_fires_for_its_pair_only(case, expect):
    sim = BatchSim(1, nthread=1)
    rows = parked_rows(sim)
    q, v = sim.qpos(rows), sim.qvel(rows)
    drone2 = q[0, 14:17].copy()
    d = sim.spec.drone
    if case == "racket":
        q[0, 42:45] = drone2 + [0, 0, d.racket_z + d.racket_half_height + 0.1 + 0.02]
        v[0, 38] = -2.0
    elif case == "body":  # from below: the frame, never the racket on top
        q[0, 42:45] = drone2 - [0, 0, d.frame_half[2] + 0.1 + 0.03]
        v[0, 38] = 2.0
    elif case == "net":
        q[0, 42:45] = [-0.2, 0.0, 1.0]
        v[0, 36] = 3.0
    elif case == "ground":
        q[0, 42:45] = [1.0, 2.5, 0.15]
        v[0, 38] = -2.0
    else:  # drop drone 2 on the ground, ball far away
        q[0, 14:17] = [drone2[0], drone2[1], 0.05]
        v[0, 14] = -1.0
    sim.set_states(slice(None), rows)
    fired = np.zeros(sim.model.nsensordata, dtype=bool)
    for _ in range(5):
        out = sim.step(np.full((1, 6, 4), -1.0 if case == "drone_ground" else d.hover_action))
        fired |= (out.sensors[0] > 0).any(axis=0)
    names = _sensor_names(sim.model)
    assert {names[i] for i in np.flatnonzero(fired)} == expect


def test_batched_stepping_equals_each_world_alone():
    rng = np.random.default_rng(7)
    batch = 5
    sim = BatchSim(batch, nthread=2)
    rows = parked_rows(sim)
    q = sim.qpos(rows)
    q[:, 42:45] = rng.uniform([-5, -2.5, 2.5], [5, 2.5, 5], size=(batch, 3))
    sim.set_states(slice(None), rows)
    actions = rng.uniform(-0.2, 0.7, size=(20, batch, 6, 4))
    alone = []
    for b in range(batch):
        one = BatchSim(1, nthread=1)
        one.set_states(slice(None), rows[b : b + 1])
        for t in range(20):
            one.step(actions[t, b : b + 1])
        alone.append(one.state[0].copy())
        one.close()
    for t in range(20):
        sim.step(actions[t])
    np.testing.assert_allclose(sim.state, np.array(alone), atol=1e-9, rtol=0)


def test_same_seed_same_trajectory():
    def run(seed):
        rng = np.random.default_rng(seed)
        sim = BatchSim(3, nthread=2)
        sim.set_states(slice(None), parked_rows(sim))
        for _ in range(15):
            sim.step(rng.uniform(-0.3, 0.8, size=(3, 6, 4)))
        return sim.state.copy()

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))


def test_exported_mjcf_loads_with_the_named_elements(tmp_path):
    path = tmp_path / "world.xml"
    export_mjcf(str(path))
    model = mujoco.MjModel.from_xml_path(str(path))
    for obj, names in [
        (mujoco.mjtObj.mjOBJ_BODY, [f"drone{i}" for i in range(6)] + ["ball"]),
        (mujoco.mjtObj.mjOBJ_GEOM, [f"racket{i}" for i in range(6)] + ["ball", "net", "ground"]),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, [f"drone{i}_rotor{k}" for i in range(6) for k in range(4)]),
    ]:
        for name in names:
            assert mujoco.mj_name2id(model, obj, name) >= 0, name
    built = build_model()
    assert model.nq == built.nq and model.nu == built.nu and model.npair == built.npair
    np.testing.assert_allclose(model.dof_damping, built.dof_damping)
    np.testing.assert_allclose(model.body_mass, built.body_mass)


def test_model_numbers_follow_the_spec():
    model = build_model()
    spec = WorldSpec()
    drone0 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "drone0")
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ball")
    assert model.body_mass[drone0] == pytest.approx(1.52)
    assert model.body_mass[ball] == pytest.approx(0.005)
    net = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "net")
    assert model.geom_pos[net][2] + model.geom_size[net][2] == pytest.approx(2.43)
    assert model.geom_size[net][1] == pytest.approx(3.0)
    assert spec.drone.max_rotor_thrust == pytest.approx(6.003, abs=1e-3)
    assert model.opt.timestep * spec.physics.substeps == pytest.approx(0.02)
    layout = layout_of(model, 6)
    assert layout.ball_racket == slice(0, 6) and layout.nsensor == model.nsensordata


def test_bad_actions_are_refused_with_the_shape_or_value():
    sim = BatchSim(2, nthread=1)
    with pytest.raises(UserError, match=r"\(2, 6, 4\).*\(2, 6, 3\)"):
        sim.step(np.zeros((2, 6, 3)))
    bad = np.zeros((2, 6, 4))
    bad[1, 3, 2] = np.nan
    with pytest.raises(UserError, match="world 1, drone 3, rotor 2"):
        sim.step(bad)


def test_a_diverging_world_is_flagged_and_the_others_step_on():
    sim = BatchSim(3, nthread=1)
    rows = parked_rows(sim)
    sim.set_states(slice(None), rows)
    sim.state[1, sim.offsets["qvel"].start + 36] = 1e300  # the ball of world 1 blows up
    out = sim.step(np.full((3, 6, 4), sim.spec.drone.hover_action))
    assert out.diverged.tolist() == [False, True, False]
    assert np.isfinite(sim.state[[0, 2]]).all()
    assert np.allclose(sim.qpos()[[0, 2], 2], 2.0, atol=1e-3)


def test_per_world_variation_changes_only_its_world():
    sim = BatchSim(2, nthread=1)
    sim.vary(restitution=np.array([0.8, 0.5]), mass_scale=np.array([1.0, 1.2]), motor_tau=np.array([0.0356, 0.06]))
    assert sim.models[0].body_mass[1] == pytest.approx(1.52)
    assert sim.models[1].body_mass[1] == pytest.approx(1.52 * 1.2)
    rows = parked_rows(sim)
    q, v = sim.qpos(rows), sim.qvel(rows)
    q[:, 42:45] = q[:, 0:3] + [0, 0, sim.spec.drone.racket_z + 0.12 + 0.05]
    v[:, 38] = -4.0
    sim.set_states(slice(None), rows)
    top = np.zeros(2)
    for _ in range(25):
        sim.step(np.full((2, 6, 4), sim.spec.drone.hover_action))
        top = np.maximum(top, sim.qpos()[:, 44] * (sim.qvel()[:, 38] > -1e9))
    assert top[1] < top[0] - 0.2  # the less elastic racket sends the ball lower
    with pytest.raises(UserError, match="restitution"):
        sim.vary(restitution=np.array([0.8, 1.5]))


def test_ctbr_tracks_a_body_rate_command():
    sim = BatchSim(1, nthread=1, action_mode="ctbr")
    sim.set_states(slice(None), parked_rows(sim))
    actions = np.zeros((1, 6, 4))
    actions[..., 3] = sim.spec.drone.hover_action
    actions[0, 0, 0] = 0.25  # roll rate 36 deg/s on drone 0
    for _ in range(10):
        sim.step(actions)
    omega = np.degrees(sim.qvel()[0, 3:6])
    assert omega[0] == pytest.approx(36.0, abs=4.0)
    assert abs(omega[1]) < 2.0 and abs(omega[2]) < 2.0
    assert np.abs(np.degrees(sim.qvel()[0, 9:12])).max() < 0.5  # drone 1 keeps still


def test_ctbr_needs_an_800_hz_physics_step():
    with pytest.raises(UserError, match="800"):
        BatchSim(1, spec=WorldSpec(), action_mode="ctbr")


def test_downwash_pushes_down_only_a_drone_below_another():
    sim = BatchSim(2, nthread=1)
    rows = parked_rows(sim)
    q = sim.qpos(rows)
    q[0, 7:10] = q[0, 0:3] - [0.0, 0.0, 0.8]  # world 0: drone 1 right below drone 0
    q[1, 7:10] = q[1, 0:3] - [0.0, 1.0, 0.8]  # world 1: the same height, 1 m to the side
    sim.set_states(slice(None), rows)
    for _ in range(10):
        sim.step(np.full((2, 6, 4), sim.spec.drone.hover_action))
    below, beside = sim.qpos()[0, 9], sim.qpos()[1, 9]
    push = 0.1 * 1.52 * 9.81 * (1 - 0.8 / 2.0)  # 10% of the upper drone's thrust, faded over 2 m
    expected_drop = 0.5 * push / 1.52 * 0.2**2  # for 0.2 s (drag and lag make it a little less)
    assert beside - below == pytest.approx(expected_drop, rel=0.25)
    assert abs(sim.qpos()[1, 2] - sim.qpos()[0, 2]) < 1e-9  # the upper drones are alike
