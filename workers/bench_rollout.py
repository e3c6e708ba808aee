"""`hcsp bench rollout`: environment steps per second with 1 and with 2 RolloutWorkers.

Each worker has one CPU and one MuJoCo thread and collects PPO data (the flat policy's sampling
included) for ``rounds`` calls of ``steps`` control steps over ``games`` games, fed by one driver
as the Coordinator feeds them (the next call is queued before the current one ends). The
waiting fraction is 1 - (time inside collect) / (wall time of the measurement), per worker.
"""

from __future__ import annotations

import os
import time
from typing import Any

from workers.raylocal import connect


def bench_rollout(games: int = 16, steps: int = 64, rounds: int = 8, counts: tuple[int, ...] = (1, 2)) -> dict:
    connect(num_cpus=max(counts))
    import ray

    from workers.config import PPOConfig
    from workers.flat import new_policy, state_of
    from workers.rollout import remote_worker

    ppo = PPOConfig()
    learner = ray.put(state_of(new_policy(0, ppo), ppo))
    opponents = ray.put([])
    worker_class = remote_worker(1)
    results: dict[str, Any] = {}
    for n in counts:
        workers = [worker_class.remote(games, nthread=1) for _ in range(n)]
        ray.get([w.collect.remote(learner, opponents, [], 8, k, True) for k, w in enumerate(workers)])  # warm up
        before = ray.get([w.load.remote() for w in workers])
        start = time.perf_counter()
        refs = [w.collect.remote(learner, opponents, [], steps, k, False) for _ in range(rounds)
                for k, w in enumerate(workers)]
        ray.get(refs)
        wall = time.perf_counter() - start
        after = ray.get([w.load.remote() for w in workers])
        env_steps = sum(a["steps"] - b["steps"] for a, b in zip(after, before, strict=True))
        waiting = [1 - (a["busy_s"] - b["busy_s"]) / wall for a, b in zip(after, before, strict=True)]
        results[str(n)] = {"env_steps": env_steps, "wall_s": round(wall, 3),
                           "env_steps_per_s": round(env_steps / wall, 1),
                           "waiting_fraction": [round(w, 4) for w in waiting]}
        for w in workers:
            ray.kill(w)
    one, two = results[str(counts[0])], results[str(counts[-1])]
    return {
        "games_per_worker": games, "steps_per_call": steps, "calls_per_worker": rounds,
        "mujoco_threads_per_worker": 1, "cpus": os.cpu_count(), "load_average": list(os.getloadavg()),
        "workers": results,
        "speedup": round(two["env_steps_per_s"] / one["env_steps_per_s"], 3),
        "target_speedup": 1.7,
    }
