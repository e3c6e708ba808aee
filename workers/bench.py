"""`hcsp bench train`: PPO training throughput against bare rollout of the same world, one run."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from sim.batch import prt_to_ctrl
from sim.bench import BareRollout
from sim.tasks import task_class
from workers.config import default_config
from workers.skills import train_skill


def bench_train(skill: str = "serve", envs: int = 512, updates: int = 3) -> dict:
    config = default_config(skill)
    config.envs = envs
    config.checkpoint_every_s = 1e9
    steps = updates * config.ppo.rollout_steps * envs
    with tempfile.TemporaryDirectory() as out:
        train_rate = train_skill(skill, config, steps, Path(out), log=lambda *_: None)["session_steps_per_s"]
    task = task_class(skill)(envs, seed=0)
    bare = BareRollout(task.sim, task.sim.state, prt_to_ctrl(np.full((envs, task.n, 4), task.hover)))
    bare.step()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < 3.0:
        bare.step()
        count += 1
    raw_rate = count * envs / (time.perf_counter() - start)
    bare.close()
    task.close()
    return {"skill": skill, "envs": envs, "train_steps_per_s": round(train_rate, 1),
            "raw_steps_per_s": round(raw_rate, 1), "ratio": round(train_rate / raw_rate, 4)}
