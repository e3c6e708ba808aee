"""`hcsp bench train`: PPO training throughput against bare rollout of the same world, one run.

The training loop is measured twice in the same run, serial (collect, then update) and
overlapped (each update beside the next collection, `SkillTrainConfig.overlap`), each over
`updates` updates from the first step (its first collection and last update included); `ratio`
is the configured default's rate over bare rollout of the same worlds and batch on `threads`
MuJoCo threads (default the CPU count, the machine's best bare rate here). `collect_ratio` is the
serial loop's collection alone (its time in the collection, the policy's sampling included, the
updates left out) over the same bare rate: the ceiling any update, however cheap, leaves a
loop that collects on those threads.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from sim.batch import prt_to_ctrl
from sim.bench import BareRollout
from sim.tasks import task_class
from workers.config import SkillTrainConfig, default_config
from workers.skills import train_skill


def bench_train(skill: str = "serve", envs: int = 512, updates: int = 16, threads: int | None = None) -> dict:
    runs, threads_of = {}, {}
    for overlap in (False, True):
        config = default_config(skill).model_copy(update={"envs": envs, "threads": threads, "overlap": overlap,
                                                          "checkpoint_every_s": 1e9})
        threads_of[overlap] = config.sim_threads()
        steps = updates * config.ppo.rollout_steps * envs
        with tempfile.TemporaryDirectory() as out:
            runs[overlap] = train_skill(skill, config, steps, Path(out), log=lambda *_: None)
    rates = {overlap: run["session_steps_per_s"] for overlap, run in runs.items()}
    collect_rate = runs[False]["collect_steps_per_s"]
    task = task_class(skill)(envs, seed=0, nthread=threads)
    bare = BareRollout(task.sim, task.sim.state, prt_to_ctrl(np.full((envs, task.n, 4), task.hover)))
    bare.step()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < 3.0:
        bare.step()
        count += 1
    raw_rate = count * envs / (time.perf_counter() - start)
    bare.close()
    task.close()
    default = SkillTrainConfig().overlap
    return {"skill": skill, "envs": envs, "updates": updates, "overlap": default,
            "bare_threads": task.sim.nthread, "serial_threads": threads_of[False], "overlap_threads": threads_of[True],
            "train_steps_per_s": round(rates[default], 1), "raw_steps_per_s": round(raw_rate, 1),
            "ratio": round(rates[default] / raw_rate, 4),
            "serial_ratio": round(rates[False] / raw_rate, 4), "overlap_ratio": round(rates[True] / raw_rate, 4),
            "collect_steps_per_s": round(collect_rate, 1), "collect_ratio": round(collect_rate / raw_rate, 4)}
