"""`ShardedRollouts`: one batch of live games split across child processes, so that the
collection's Python (skill inference, the game, the referee), and not only its physics, runs on
every core; the caller's process is left free to update beside it (`submit_high_level`).

A shard is a `workers.rollout.Rollouts` of its share of the games on one MuJoCo thread, in a
process of its own (spawned, so it holds no copy of the caller's threads or locks). Shard k plays
with seed `seed + SHARD_SEED * k`: a given shard count gives the same games every run, but two
counts give different ones. Each answer carries its shards' core time (`cpu_s`), which the
caller's own clock does not see.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from typing import Any

import numpy as np

from sim.errors import UserError, first_line

SHARD_SEED = 1_000_003


def _serve(conn: Any, games: int, nthread: int, core: int | None = None) -> None:
    """A shard's loop: (method, kwargs) in, (ok, value, core seconds) out, until None. With `core`
    (also set by the parent as it starts), every thread the process makes runs on that core."""
    from workers.rollout import Rollouts

    if core is not None:
        os.sched_setaffinity(0, {core})
    rollouts = Rollouts(games, nthread=nthread)
    while (call := conn.recv()) is not None:
        method, kwargs = call
        start = time.process_time()
        try:
            value = getattr(rollouts, method)(**kwargs)
            conn.send((True, value, time.process_time() - start))
        except Exception as exc:  # the caller raises it, naming the shard, in one line
            conn.send((False, f"{type(exc).__name__}: {first_line(exc)}", time.process_time() - start))
    conn.close()


def split(games: int, shards: int, caller_share: float = 0.0) -> list[int]:
    """Games per shard, as even as they go (the first ones take one more). With `caller_share`
    (the caller's work on the first shard's core, as a share of the whole collection's core time),
    the first shard takes fewer, so that each core carries the same: (1 + s) / n of the collection
    less s for the first, (1 + s) / n for each other (at least one game each)."""
    if shards < 1 or games < shards:
        raise UserError(f"{games} games in {shards} processes: give at least one game per process, "
                        "and at least one process")
    if caller_share <= 0.0 or shards == 1:
        return [games // shards + (k < games % shards) for k in range(shards)]
    first = max(1, min(games - (shards - 1), round(games * ((1.0 + caller_share) / shards - caller_share))))
    return [first, *split(games - first, shards - 1)]


def pinnable(processes: int) -> list[int] | None:
    """The cores, one per shard, when this process may run on at least that many (else None)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[:processes] if len(allowed) >= processes else None


def merge_high_level(outs: list[dict[str, Any]]) -> dict[str, Any]:
    """The shards' `Rollouts.collect_high_level` answers as one: transitions joined (each chain
    keeps pointing into its own part), counts summed, the skills' mean KL averaged over the
    shards that have one."""
    from workers.mappo import EventBatch

    merged = {"events": EventBatch.concat([o["events"] for o in outs]),
              **{k: sum(int(o[k]) for o in outs) for k in ("wins", "draws", "losses", "env_steps")},
              "wall_s": max(float(o["wall_s"]) for o in outs)}
    if "skill_events" in outs[0]:
        merged["skill_events"] = {key: EventBatch.concat([o["skill_events"][key] for o in outs])
                                  for key in outs[0]["skill_events"]}
        kls = [o["mean_kl"] for o in outs if o.get("mean_kl") is not None]
        merged["mean_kl"] = float(np.mean(kls)) if kls else None
    return merged


class Pending:
    """A collection under way in the shards; `result()` waits for it and merges it."""

    def __init__(self, owner: ShardedRollouts, merge) -> None:
        self.owner, self.merge, self._value = owner, merge, None

    def result(self) -> dict[str, Any]:
        if self._value is None:
            outs, cpu = self.owner._gather()
            self._value = {**self.merge(outs), "cpu_s": cpu}
        return self._value


class ShardedRollouts:
    """`games` live games in `processes` child processes (see the module's text). It answers
    `collect_high_level` as `Rollouts` does, or `submit_high_level` to collect while the caller
    works; `play` runs in the first shard. Close it (or use it in a `with`) to end them."""

    asynchronous = True

    def __init__(self, games: int, processes: int = 2, nthread: int = 1, caller_share: float = 0.0) -> None:
        """`caller_share` > 0: the caller updates beside each collection, taking that share of the
        collection's core time. Then each shard runs on a core of its own, the caller on the first
        shard's, and that shard plays fewer games (`split`), so that no core waits for another and
        no two processes share a core unbalanced (where this process may run on fewer cores than
        `processes`, nothing is pinned and the games stay even)."""
        cores = pinnable(processes) if caller_share > 0.0 else None
        self.batch, self.nthread = games, nthread
        self.sizes = split(games, processes, caller_share if cores else 0.0)
        self._affinity = None
        if cores:  # the caller beside the first shard; its own affinity is given back at close
            self._affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cores[0]})
        ctx = multiprocessing.get_context("spawn")
        self._conns, self._procs, self._waiting = [], [], False
        for k, size in enumerate(self.sizes):
            parent, child = ctx.Pipe()
            core = cores[k] if cores else None
            proc = ctx.Process(target=_serve, args=(child, size, nthread, core), daemon=True, name="hcsp-shard")
            proc.start()
            if core is not None:
                os.sched_setaffinity(proc.pid, {core})
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    def _send(self, method: str, kwargs: list[dict[str, Any]]) -> None:
        if self._waiting:
            raise RuntimeError("a collection is still under way in the shards: take its result first")
        for conn, kw in zip(self._conns, kwargs, strict=False):
            conn.send((method, kw))
        self._sent = len(kwargs)
        self._waiting = True

    def _gather(self) -> tuple[list[Any], float]:
        outs, cpu, errors = [], 0.0, []
        for k, conn in enumerate(self._conns[: self._sent]):
            try:
                ok, value, core = conn.recv()
            except EOFError:
                ok, value, core = False, f"its process ended (exit code {self._procs[k].exitcode})", 0.0
            cpu += core
            (outs.append(value) if ok else errors.append(f"shard {k}: {value}"))
        self._waiting = False
        if errors:
            raise RuntimeError("; ".join(errors))
        return outs, cpu

    def submit_high_level(self, learner: dict[str, Any], opponents: list[dict], weights: list[float], steps: int,
                          seed: int, reset: bool, **kwargs: Any) -> Pending:
        """`Rollouts.collect_high_level` in every shard, started now; `.result()` merges it."""
        self._send("collect_high_level", [
            {"learner": learner, "opponents": opponents, "weights": weights, "steps": steps,
             "seed": seed + SHARD_SEED * k, "reset": reset, **kwargs} for k in range(len(self.sizes))])
        return Pending(self, merge_high_level)

    def collect_high_level(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        return self.submit_high_level(*args, **kwargs).result()

    def play(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """`Rollouts.play` in the first shard (its games: `sizes[0]`)."""
        names = ("side_a", "weights_a", "side_b", "weights_b", "episodes", "seed", "replay")
        self._send("play", [{**dict(zip(names, args, strict=False)), **kwargs}])
        return self._gather()[0][0]

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(None)
                conn.close()
            except (OSError, BrokenPipeError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
        self._conns, self._procs = [], []
        if self._affinity is not None:
            os.sched_setaffinity(0, self._affinity)
            self._affinity = None

    def __enter__(self) -> ShardedRollouts:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
