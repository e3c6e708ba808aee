"""`hcsp bench train`: PPO training throughput against bare rollout of the same world, one run.

The training loop is measured twice in the same run, serial (collect, then update) and
overlapped (each update beside the next collection, `SkillTrainConfig.overlap`), each over
`updates` updates from the first step (its first collection and last update included); `ratio`
is the configured default's rate over bare rollout of the same worlds and batch on `threads`
MuJoCo threads (default the CPU count, the machine's best bare rate here). `collect_ratio` is the
serial loop's collection alone (its time in the collection, the policy's sampling included, the
updates left out) over the same bare rate: the ceiling any update, however cheap, leaves a
loop that collects on those threads.

The loop's own bound (`loop_bound`): on C cores no loop runs faster than C over its core time per
step, collection's and update's together (every thread of the process, measured in the serial
run). `overlap_to_bound` is the overlapped loop's rate over that bound; `parts` says where the
core time goes.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from sim.batch import prt_to_ctrl
from sim.bench import BareRollout
from sim.tasks import task_class
from workers.config import SkillTrainConfig, default_config
from workers.skills import train_skill


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def loop_bound(steps: int, parts_cpu_s: dict[str, float], rates: dict[str, float], n_cores: int | None = None) -> dict:
    """A training loop against its bound: ``parts_cpu_s`` is the core time each part of the loop
    took over ``steps`` environment steps (serial, so each part's is its own), ``rates`` the
    loops measured (steps/s). The bound is the cores (``n_cores``, else those this process may
    run on now) over the core time per step."""
    n_cores = n_cores or cores()
    per_step = sum(parts_cpu_s.values()) / steps
    bound = n_cores / per_step
    return {"cores": n_cores, "core_ms_per_1000_steps": round(1e6 * per_step, 2),
            "bound_steps_per_s": round(bound, 1),
            "parts": {name: round(cpu / sum(parts_cpu_s.values()), 4) for name, cpu in parts_cpu_s.items()},
            **{f"{name}_to_bound": round(rate / bound, 4) for name, rate in rates.items()}}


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
    serial = runs[False]
    steps = updates * default_config(skill).ppo.rollout_steps * envs
    bound = loop_bound(steps, {"collection": serial["collect_cpu_s"], "update": serial["update_cpu_s"]},
                       {"serial": rates[False], "overlap": rates[True]})
    return {"skill": skill, "envs": envs, "updates": updates, "overlap": default,
            "collect_alone_steps_per_s": round(collect_rate, 1),
            "update_alone_steps_per_s": round(steps / max(serial["update_s"], 1e-9), 1), **bound,
            "bare_threads": task.sim.nthread, "serial_threads": threads_of[False], "overlap_threads": threads_of[True],
            "train_steps_per_s": round(rates[default], 1), "raw_steps_per_s": round(raw_rate, 1),
            "ratio": round(rates[default] / raw_rate, 4),
            "serial_ratio": round(rates[False] / raw_rate, 4), "overlap_ratio": round(rates[True] / raw_rate, 4),
            "collect_steps_per_s": round(collect_rate, 1), "collect_ratio": round(collect_rate / raw_rate, 4)}
