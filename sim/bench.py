"""`hcsp bench sim`: `BatchSim` against bare `mujoco.rollout` on the same model, in one run."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import mujoco
import numpy as np
from mujoco import rollout

from sim.batch import CTRL, STATE_SPEC, BatchSim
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


def bench_sim(batch: int = 256, nthread: int | None = None, seconds: float = 3.0,
              spec: WorldSpec | None = None) -> dict:
    """Control steps of whole 3v3 worlds per second, through BatchSim and through bare rollout.

    Both step the same B worlds from the same parked hover state with the same held controls,
    one control step (all substeps) per rollout call, feeding the last state back in.
    """
    spec = spec or WorldSpec()
    nthread = nthread or os.cpu_count() or 1
    sim = BatchSim(batch, spec, nthread=nthread)
    start = parked_rows(sim)
    sim.set_states(slice(None), start)
    actions = hover_actions(sim)

    def wrapped() -> None:
        sim.step(actions)

    model, substeps = sim.model, spec.physics.substeps
    models = [model] * batch
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    pool = rollout.Rollout(nthread=nthread)
    initial = start.copy()
    control = np.broadcast_to((actions.reshape(batch, -1) + 1.0) * 0.5, (substeps, batch, model.nu))
    control = np.ascontiguousarray(control.transpose(1, 0, 2))
    states = np.zeros((batch, substeps, mujoco.mj_stateSize(model, STATE_SPEC)))
    sensors = np.zeros((batch, substeps, model.nsensordata))

    def bare() -> None:
        pool.rollout(models, datas, initial, control, control_spec=CTRL, skip_checks=True, nstep=substeps,
                     state=states, sensordata=sensors)
        initial[:] = states[:, -1]

    # Interleave the two so that machine noise falls on both alike.
    raw, wrapped_rate = [], []
    rounds = 6
    for _ in range(rounds):
        raw.append(_rate(bare, seconds / (2 * rounds)))
        wrapped_rate.append(_rate(wrapped, seconds / (2 * rounds)))
    pool.close()
    sim.close()
    raw_steps, sim_steps = batch * float(np.median(raw)), batch * float(np.median(wrapped_rate))
    return {
        "batch": batch,
        "threads": nthread,
        "dt": spec.physics.dt,
        "substeps": substeps,
        "raw_steps_per_s": round(raw_steps, 1),
        "sim_steps_per_s": round(sim_steps, 1),
        "physics_steps_per_s": round(sim_steps * substeps, 1),
        "ratio": round(sim_steps / raw_steps, 4),
    }
