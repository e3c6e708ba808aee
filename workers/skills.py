"""Stage I, the policy side: train a skill with PPO, evaluate it, and load frozen partners.

`train_skill` shows progress (steps, steps/s, ETA, mean return, success rate), writes
TensorBoard scalars and a checkpoint every few minutes, and resumes from its last checkpoint.
"""

from __future__ import annotations

import copy
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from sim.errors import UserError
from sim.tasks import SkillTask, task_class
from workers import checkpoint
from workers.config import SkillTrainConfig
from workers.imitation import imitate_autopilot
from workers.policy import FrozenSkill, SkillPolicy
from workers.ppo import PPO, Rollout
from workers.progress import ProgressLog


def load_partners(task_cls: type[SkillTask], config: SkillTrainConfig) -> tuple[dict, list[dict]]:
    """The frozen skills a task chains, as callables, and their identities (skill, sha256)."""
    return load_skills(task_cls.chained, config)


def load_skills(names, config: SkillTrainConfig) -> tuple[dict, list[dict]]:
    """Frozen skills by name (config.partners paths, else the shipped checkpoints) and their identities."""
    partners, identities = {}, []
    for name in names:
        path = Path(config.partners[name]) if name in config.partners else checkpoint.shipped_checkpoint(name)
        policy, manifest, _ = checkpoint.load(path, skill=name)
        partners[name] = FrozenSkill(policy)
        identities.append({"skill": name, "sha256": checkpoint.file_sha256(path),
                           "weights_sha256": manifest["weights_sha256"]})
    return partners, identities


def _threads(config: SkillTrainConfig) -> None:
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)


class EpisodeStats:
    """Returns and outcomes of finished episodes, over a moving window."""

    def __init__(self, envs: int, window: int = 500) -> None:
        self.running = np.zeros(envs)
        self.returns: list[float] = []
        self.success: list[bool] = []
        self.window = window

    def add(self, reward: np.ndarray, done: np.ndarray, success: np.ndarray) -> None:
        self.running += reward
        ended = np.flatnonzero(done)
        self.returns += self.running[ended].tolist()
        self.success += success[ended].tolist()
        self.running[ended] = 0.0
        self.returns, self.success = self.returns[-self.window :], self.success[-self.window :]

    def summary(self) -> dict[str, float]:
        if not self.returns:
            return {"mean_return": float("nan"), "success_rate": float("nan")}
        return {"mean_return": float(np.mean(self.returns)), "success_rate": float(np.mean(self.success))}


class _StopOnSignal:
    """SIGTERM (and SIGINT, which background jobs ignore) ends training after the current update,
    with a checkpoint, instead of losing the work since the last periodic save."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.requested = True

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def train_skill(name: str, config: SkillTrainConfig, steps: int, out: Path, log=print) -> dict:
    task_cls = task_class(name)
    _threads(config)
    torch.manual_seed(config.seed)
    partners, chained_with = load_partners(task_cls, config)
    task = task_cls(config.envs, seed=config.seed, nthread=config.sim_threads(), weights=config.rewards,
                    partners=partners)
    policy = SkillPolicy(task.obs_dim, 4, config.ppo)
    ppo = PPO(policy, config.ppo, seed=config.seed)
    last = out / "last.pt"
    done_steps, wall_before, updates = 0, 0.0, 0
    if last.exists():
        loaded, manifest, trainer = checkpoint.load(last, skill=name)
        policy.load_state_dict(loaded.state_dict())
        if trainer is not None:
            ppo.optimizer.load_state_dict(trainer["optimizer"])
            updates = int(trainer["updates"])
        done_steps, wall_before = manifest["steps"], manifest["wall_time_s"]
        log(f"resuming {name} from {last} at {done_steps} steps")
    elif config.init_from:
        start, start_manifest, _ = checkpoint.load(config.init_from)
        if start_manifest["obs_dim"] != task.obs_dim:
            raise UserError(f"init_from {config.init_from}: a {start_manifest['skill']} checkpoint observes "
                            f"{start_manifest['obs_dim']} values, {name} {task.obs_dim}")
        policy.load_state_dict(start.state_dict())
        log(f"starting {name} from the weights of {config.init_from} ({start_manifest['skill']}, "
            f"sha256 {checkpoint.file_sha256(config.init_from)[:12]})")
    if not last.exists() and config.imitate_rounds:
        began = time.perf_counter()
        imitate_autopilot(task, policy, config.imitate_rounds, log=log)
        wall_before = time.perf_counter() - began  # the checkpoint's wall time includes the imitation
        with torch.no_grad():  # PPO explores around the imitated mean with the configured noise
            policy.log_std.fill_(float(np.log(config.ppo.init_std)))
    stats = EpisodeStats(config.envs)
    c = config.ppo
    # The policy that acts: the learner itself, or (overlap) a copy that is one update behind it
    actor = copy.deepcopy(policy) if config.overlap else policy
    buffers = [Rollout.empty(c.rollout_steps, config.envs, task.obs_dim, 4) for _ in range(2 if config.overlap else 1)]
    obs = task.reset()
    start, last_save = time.perf_counter(), time.perf_counter()
    per_update = c.rollout_steps * config.envs

    def save(path: Path) -> dict:
        return checkpoint.save(path, policy, name, config.model_dump(), done_steps,
                               wall_before + time.perf_counter() - start, chained_with,
                               trainer={"optimizer": ppo.optimizer.state_dict(), "updates": updates})

    def collect(rollout: Rollout) -> np.ndarray:
        """Fills `rollout` with the actor's next c.rollout_steps steps; returns the value after them."""
        nonlocal obs
        for t in range(c.rollout_steps):
            x, action, logp, value = actor.sample(obs)
            step = task.step(action)
            reward = step.reward.copy()
            if step.timeout.any():  # a time limit is not a terminal state: bootstrap its value
                reward[step.timeout] += c.gamma * actor.values(step.final_obs[step.timeout])
            rollout.obs[t], rollout.actions[t], rollout.logp[t], rollout.values[t] = x, action, logp, value
            rollout.rewards[t], rollout.dones[t] = reward, step.done
            stats.add(step.reward, step.done, step.success)
            obs = step.obs
        return actor.values(obs)

    def sync() -> None:
        """The actor takes the learner's weights; the learner the actor's observation statistics."""
        policy.obs_norm.load_state_dict(actor.obs_norm.state_dict())
        actor.load_state_dict(policy.state_dict())

    first_step = done_steps
    stop = _StopOnSignal()
    progress = ProgressLog(out, name, steps, done=done_steps, postfix=("mean_return", "success_rate", "steps_per_s"),
                           every=10, log=log)
    learner = ThreadPoolExecutor(1, thread_name_prefix="ppo-update") if config.overlap else None
    pending = None  # the update running beside the collection (overlap)
    # Where this session's wall time went: collecting, and updating (serial) or waiting for the
    # update beside the collection to finish (overlap); and the process's core time in each (every
    # thread's: MuJoCo's, PyTorch's), from which a machine's bound on the loop follows
    timing = {"collect_s": 0.0, "update_s": 0.0, "collect_cpu_s": 0.0, "update_cpu_s": 0.0}

    @contextmanager
    def timed(key: str):
        began, cpu = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            timing[key] += time.perf_counter() - began
            timing[key.replace("_s", "_cpu_s")] += time.process_time() - cpu

    def finish() -> dict:
        """Waits for the running update (if any), syncs the actor, and returns its losses."""
        nonlocal pending
        if pending is None:
            return {}
        with timed("update_s"):
            losses, pending = pending.result(), None
        sync()
        return losses

    def save_if_due() -> None:
        nonlocal last_save
        if time.perf_counter() - last_save > config.checkpoint_every_s:
            save(last)
            last_save = time.perf_counter()

    try:
        while done_steps < steps and not stop.requested:
            rollout = buffers[updates % len(buffers)]
            with timed("collect_s"):
                last_value = collect(rollout)
            if learner is None:
                with timed("update_s"):
                    losses = ppo.update(rollout, last_value)
            else:
                # the update of the previous rollout ran during this collection; with none in
                # flight the checkpoint holds every update it counts; then this rollout's update
                # runs beside the next collection
                losses = finish()
                save_if_due()
                pending = learner.submit(ppo.update, rollout, last_value, stale=True)
            updates += 1
            done_steps += per_update
            elapsed = time.perf_counter() - start
            summary = {**stats.summary(), **losses, "steps": done_steps,
                       "steps_per_s": (done_steps - first_step) / max(elapsed, 1e-9),
                       "wall_time_s": wall_before + elapsed}
            eta = (steps - done_steps) / max(summary["steps_per_s"], 1e-9)
            progress.record(summary, done_steps, per_update, line={
                "steps_per_s": round(summary["steps_per_s"]), "eta_s": round(eta),
                "mean_return": summary["mean_return"], "success_rate": summary["success_rate"]})
            if learner is None:
                save_if_due()
    finally:
        finish()
        if learner is not None:
            learner.shutdown()
        stop.restore()
        progress.close()
        manifest = save(last)
        task.close()
    if stop.requested:
        log(f"{name}: stopped by signal at {done_steps} steps; saved {last}")
    session = done_steps - first_step
    return {"skill": name, "checkpoint": str(last), **manifest, **stats.summary(),
            "session_steps_per_s": session / max(time.perf_counter() - start, 1e-9),
            "collect_steps_per_s": session / max(timing["collect_s"], 1e-9), **timing}


def evaluate_skill(name: str, path: str | Path, episodes: int, seed: int, config: SkillTrainConfig | None = None,
                   nthread: int | None = None, bank_size: int = 2048) -> dict:
    """Runs `episodes` episodes (one per world, deterministic actions) and reports the success
    rate, the median target error and the counts per failure reason; for a skill that sends the
    ball over the net (Serve, Attack), also the rate of legal hits that landed in the other
    team's court, wherever they aimed (`in_court_rate`; None for the others). A chained skill's
    starts come from banks of `bank_size` states recorded at its partners' hits."""
    task_cls = task_class(name)
    policy, manifest, _ = checkpoint.load(path, skill=name)
    config = config or SkillTrainConfig()
    partners, chained_with = load_partners(task_cls, config)
    task = task_cls(episodes, seed=seed, nthread=nthread, weights=manifest["config"].get("rewards"),
                    partners=partners, bank_size=bank_size)
    frozen = FrozenSkill(policy)
    obs = task.reset()
    finished = np.zeros(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    error = np.full(episodes, np.nan)
    failures: dict[str, int] = {}
    while not finished.all():
        step = task.step(frozen(obs))
        obs = step.obs
        ended = np.flatnonzero(step.done)
        for world, why in zip(ended, step.failure, strict=True):
            if finished[world]:
                continue
            finished[world] = True
            success[world] = step.success[world]
            error[world] = step.error[world]
            failures[why] = failures.get(why, 0) + 1
    task.close()
    measured = error[np.isfinite(error)]
    return {
        "skill": name,
        "episodes": episodes,
        "seed": seed,
        "success_rate": float(success.mean()),
        "in_court_rate": (sum(failures.get(why, 0) for why in task_cls.IN_COURT) / episodes
                          if task_cls.IN_COURT else None),
        "median_target_error_m": float(np.median(measured)) if measured.size else None,
        "failures": dict(sorted(failures.items())),
        "checkpoint_sha256": checkpoint.file_sha256(path),
        "chained_with": chained_with,
    }


def evaluate_chain(episodes: int, seed: int, config: SkillTrainConfig | None = None,
                   nthread: int | None = None, opening: str = "serve", bank_size: int = 2048) -> dict:
    """The one-sided rally chain (sim.chain) from the other team's `opening` hit, with the shipped
    skills (or config.partners)."""
    from sim.chain import chain_class, run_chain

    policies, identities = load_skills(chain_class(opening).skills(), config or SkillTrainConfig())
    result = run_chain(policies, episodes, seed=seed, nthread=nthread, opening=opening, bank_size=bank_size)
    return {**result.summary(), "opening": opening, "seed": seed, "skills": identities}
