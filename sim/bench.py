"""`hcsp bench sim`: `BatchSim` against bare `mujoco.rollout` on the same model, in one run."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import mujoco
import numpy as np
from mujoco import rollout

from sim.batch import CTRL, STATE_SPEC, BatchSim, prt_to_ctrl
from sim.calibrate import hover_actions, parked_rows
from sim.spec import WorldSpec


def _rate(step: Callable[[], None], seconds: float) -> float:
    """Calls per second of `step` over about `seconds` (after one warm-up call)."""
    step()
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or n < 3:
        step()
        n += 1
    return n / elapsed


class BareRollout:
    """The baseline: bare `mujoco.rollout` on the same model and substeps, one control step per
    call from the last state, with held controls and no Python work besides feeding the state."""

    def __init__(self, sim: BatchSim, start: np.ndarray, ctrl: np.ndarray) -> None:
        model, self.substeps = sim.model, sim.substeps
        batch, nthread = sim.batch, sim.nthread
        self.models = [model] * batch
        self.datas = [mujoco.MjData(model) for _ in range(nthread)]
        self.pool = rollout.Rollout(nthread=nthread)
        self.initial = start.copy()
        self.control = np.ascontiguousarray(np.broadcast_to(ctrl[:, None, :], (batch, self.substeps, model.nu)))
        self.states = np.zeros((batch, self.substeps, mujoco.mj_stateSize(model, STATE_SPEC)))
        self.sensors = np.zeros((batch, self.substeps, model.nsensordata))

    def step(self) -> None:
        self.pool.rollout(self.models, self.datas, self.initial, self.control, control_spec=CTRL, skip_checks=True,
                          nstep=self.substeps, state=self.states, sensordata=self.sensors)
        self.initial[:] = self.states[:, -1]

    def close(self) -> None:
        self.pool.close()


def compare(bare: Callable[[], None], wrapped: Callable[[], None], seconds: float,
            rounds: int = 8) -> tuple[float, float]:
    """Calls per second of each: the median of interleaved short rounds, so that other work on a
    shared machine falls on both alike (the best round proved less stable: one lucky round decides)."""
    raw, ours = [], []
    for _ in range(rounds):
        raw.append(_rate(bare, seconds / (2 * rounds)))
        ours.append(_rate(wrapped, seconds / (2 * rounds)))
    return float(np.median(raw)), float(np.median(ours))


def bench_sim(batch: int = 256, nthread: int | None = None, seconds: float = 3.0,
              spec: WorldSpec | None = None) -> dict:
    """Control steps of whole 3v3 worlds per second, through BatchSim and through bare rollout.

    Both step the same B worlds from the same parked hover state with the same held controls.
    """
    spec = spec or WorldSpec()
    nthread = nthread or os.cpu_count() or 1
    sim = BatchSim(batch, spec, nthread=nthread)
    start = parked_rows(sim)
    sim.set_states(slice(None), start)
    actions = hover_actions(sim)
    bare = BareRollout(sim, start, prt_to_ctrl(actions))
    raw, ours = compare(bare.step, lambda: sim.step(actions), seconds)
    bare.close()
    sim.close()
    return {
        "batch": batch,
        "threads": nthread,
        "dt": spec.physics.dt,
        "substeps": spec.physics.substeps,
        "raw_steps_per_s": round(batch * raw, 1),
        "sim_steps_per_s": round(batch * ours, 1),
        "physics_steps_per_s": round(batch * ours * spec.physics.substeps, 1),
        "ratio": round(ours / raw, 4),
    }


def bench_game(batch: int = 256, nthread: int | None = None, seconds: float = 3.0, seed: int = 0) -> dict:
    """The game step (physics, referee, both teams' observations) against bare rollout.

    The drones fly under the position controller toward their posts while points are served,
    end and reset, so the referee and the resets do their real work.
    """
    from sim.game import VolleyballGame
    from sim.observations import high_level_obs

    nthread = nthread or os.cpu_count() or 1
    game = VolleyballGame(batch, seed=seed, nthread=nthread)
    view = game.reset()
    rng = np.random.default_rng(seed)
    hover = game.spec.drone.hover_action
    actions = np.clip(hover + 0.05 * rng.standard_normal((batch, game.n, 4)), -1, 1)
    points = 0

    def wrapped() -> None:
        nonlocal view, points
        step = game.step(actions)
        high_level_obs(step.view)
        points += int(step.done.sum())

    bare = BareRollout(game.sim, game.sim.state, prt_to_ctrl(actions))
    raw, ours = compare(bare.step, wrapped, seconds)
    bare.close()
    game.close()
    return {
        "batch": batch,
        "threads": nthread,
        "raw_steps_per_s": round(batch * raw, 1),
        "game_steps_per_s": round(batch * ours, 1),
        "ratio": round(ours / raw, 4),
        "points_finished": points,
    }
