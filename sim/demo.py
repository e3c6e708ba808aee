"""`hcsp demo`: six drones hold their posts under a position controller while the ball is served.

The server rises under the falling ball and bounces it on its racket; the terminal gets a
summary of the hits, the ball's path and how well the others held their posts.
"""

from __future__ import annotations

import time

import numpy as np

from sim.batch import BatchSim
from sim.control import PositionController
from sim.spec import N_DRONES, WorldSpec

# Posts in the world frame: team 0 on x > 0, team 1 mirrored. Drone 0 serves.
POSTS = np.array([[6.0, 0.0, 1.9], [2.0, -2.0, 1.8], [2.0, 1.5, 2.5],
                  [-4.0, 0.0, 1.0], [-2.0, 2.0, 1.8], [-2.0, -1.5, 2.5]])


def run_demo(seconds: float = 4.0, spec: WorldSpec | None = None) -> dict:
    spec = spec or WorldSpec()
    sim = BatchSim(1, spec, nthread=1)
    qpos = np.zeros((1, sim.model.nq))
    for i in range(N_DRONES):
        qpos[0, 7 * i : 7 * i + 3] = POSTS[i]
        qpos[0, 7 * i + 3] = 1.0
    qpos[0, 42:45] = [6.0, 0.05, 4.9]  # released at rest about 3 m above the server
    qpos[0, 45] = 1.0
    hover = (spec.drone.hover_action + 1.0) / 2.0
    sim.set_states(slice(None), sim.make_states(qpos, act=np.full((1, sim.model.nu), hover)))
    controller = PositionController(spec.drone)
    hits = np.zeros(N_DRONES, dtype=int)
    touching = np.zeros(N_DRONES, dtype=bool)
    post_error = np.zeros(N_DRONES)
    ball_top = 0.0
    steps = round(seconds * spec.physics.control_hz)
    start = time.perf_counter()
    for _ in range(steps):
        q, v = sim.qpos()[0], sim.qvel()[0]
        drones = q[:42].reshape(N_DRONES, 7)
        vels = v[:36].reshape(N_DRONES, 6)
        ball = q[42:45]
        target = POSTS.copy()
        if ball[2] > drones[0, 2]:  # the server stays under the ball and rises to meet it
            target[0] = [ball[0], ball[1], min(2.6, ball[2] - 0.6)]
        actions = controller(drones[:, :3], drones[:, 3:], vels[:, :3], vels[:, 3:], target)
        out = sim.step(actions[None])
        contact = out.sensors[0, :, sim.layout.ball_racket] > 0  # (substeps, drones)
        rising = contact & ~np.vstack([touching[None], contact[:-1]])
        hits += rising.sum(axis=0)
        touching = contact[-1]
        post_error[1:] = np.maximum(post_error[1:], np.linalg.norm(drones[1:, :3] - POSTS[1:], axis=1))
        ball_top = max(ball_top, float(ball[2]))
    wall = time.perf_counter() - start
    sim.close()
    return {
        "simulated_s": seconds,
        "wall_s": round(wall, 3),
        "racket_hits": hits.tolist(),
        "ball_final": [round(float(x), 3) for x in sim.qpos()[0, 42:45]],
        "ball_highest_m": round(ball_top, 3),
        "max_post_error_m": [round(float(x), 3) for x in post_error[1:]],
    }


def print_summary(result: dict) -> None:
    print(f"hcsp demo: {result['simulated_s']:.1f} s of 3v3 volleyball world in {result['wall_s']:.2f} s wall")
    print(f"  server (drone0) racket hits: {result['racket_hits'][0]}; others: {result['racket_hits'][1:]}")
    print(f"  ball highest {result['ball_highest_m']:.2f} m, final position {result['ball_final']}")
    print(f"  drones 1-5 stayed within {max(result['max_post_error_m']):.3f} m of their posts")
