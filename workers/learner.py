"""The Learners: PPO updates of one flat policy (or MAPPO updates of one high level) from the
trajectories of many RolloutWorkers.

Trajectories (from `Rollouts.collect`) are joined along the environment axis. Workers act with
a copy of the policy and do not keep its observation statistics; the Learner takes them in from
the raw observations after each update, so the next weights it sends carry them.
"""

from __future__ import annotations

from typing import Any

import torch

from workers.config import PPOConfig
from workers.flat import TEAM, PolicyState, from_state, new_policy, state_of
from workers.ppo import PPO, Rollout


class Resumable:
    """`snapshot` and `restore` of a learner (`self.policy`, `self.ppo.optimizer` and its counts),
    for a redone training job to go on from (`league.running.training_jobs`)."""

    COUNTS = ("updates", "env_steps", "transitions")  # the counts a snapshot carries, those it has

    def snapshot(self) -> dict[str, Any]:
        """What `restore` takes to go on from here: the policy, its optimiser and the counts."""
        return {"policy": self.policy.state_dict(), "optimizer": self.ppo.optimizer.state_dict(),
                **{k: getattr(self, k) for k in self.COUNTS if hasattr(self, k)}}

    def restore(self, snapshot: dict[str, Any]) -> None:
        """The learner as it was at `snapshot` (of a learner reset with the same settings)."""
        self.policy.load_state_dict(snapshot["policy"])
        self.ppo.optimizer.load_state_dict(snapshot["optimizer"])
        for k in self.COUNTS:
            if k in snapshot:
                setattr(self, k, int(snapshot[k]))


class Learner(Resumable):
    """Trains one policy at a time; `reset` starts the next one in the same process."""

    def __init__(self, torch_threads: int = 1) -> None:
        torch.set_num_threads(torch_threads)
        self.ppo: PPO | None = None

    def reset(self, ppo: dict[str, Any], seed: int, start: PolicyState | None = None) -> None:
        """A new policy (``start``'s weights, else random from ``seed``) and optimiser."""
        self.config = PPOConfig.model_validate(ppo)
        self.policy = from_state(start).train() if start is not None else new_policy(seed, self.config)
        self.ppo = PPO(self.policy, self.config, seed=seed)
        self.updates = 0
        self.env_steps = 0

    def state(self) -> PolicyState:
        return state_of(self.policy, self.config)

    def update(self, *rollouts: Rollout, stale: bool = False) -> dict[str, float]:
        """One PPO update from the workers' rollouts (joined along the environment axis); `stale`:
        they acted one update behind this policy (the overlapped loop)."""
        rollout = Rollout.concat(list(rollouts))
        stats = self.ppo.update(rollout, stale=stale)
        self.policy.obs_norm.update(torch.as_tensor(rollout.raw_obs))
        self.updates += 1
        self.env_steps += rollout.env_steps
        return {**stats, **point_outcomes(rollout), "updates": self.updates, "env_steps": self.env_steps}


def point_outcomes(rollout: Rollout) -> dict[str, Any]:
    """The learner's points in a flat rollout (each drone of a team gets the team's +-1 at the
    point's end, 0 for a draw): points played and the win rate, a draw counting half."""
    ended = rollout.dones > 0
    w, l = int((rollout.rewards[ended] > 0).sum()) // TEAM, int((rollout.rewards[ended] < 0).sum()) // TEAM
    points = int(ended.sum()) // TEAM
    d = points - w - l
    return {"points": points, "win_rate": (w + 0.5 * d) / points if points else None}


class HighLevelLearner(Resumable):
    """MAPPO updates of one high level (Stage II's best response) from the event transitions of
    many RolloutWorkers (`Rollouts.collect_high_level`); `reset` starts the next one."""

    def __init__(self, torch_threads: int = 1) -> None:
        torch.set_num_threads(torch_threads)

    def reset(self, head_sizes: list[int], ppo: dict[str, Any], seed: int, refined: list[dict] | None = None,
              init: str | None = None, skills: dict[str, str] | None = None) -> None:
        """A new high level for heads `head_sizes` (a fresh one, or grown from the checkpoint
        `init`: `HighLevelPolicy.grown`), playing the skill pool grown by `refined`, its drones
        running `skills` ({pool key: skill checkpoint}) instead of the pool's."""
        from workers import highlevel
        from workers.mappo import HighLevelPPO, HighLevelPPOConfig

        torch.manual_seed(seed)
        if init is not None:
            self.policy = highlevel.load(init)[0].grown(tuple(head_sizes)).train()
        else:
            self.policy = highlevel.HighLevelPolicy(tuple(head_sizes))
        self.refined = list(refined or [])
        self.skills = dict(skills or {})
        self.ppo = HighLevelPPO(self.policy, HighLevelPPOConfig(**ppo), seed=seed)
        self.updates = 0
        self.env_steps = 0
        self.transitions = 0

    def state(self) -> dict[str, Any]:
        return {"head_sizes": list(self.policy.head_sizes), "refined": self.refined,
                "weights": {k: v.detach().clone() for k, v in self.policy.state_dict().items()},
                **({"skills": self.skills} if self.skills else {})}

    def update(self, *collected: dict[str, Any], stale: bool = False) -> dict[str, Any]:
        """One update from the workers' collections (`stale`: they acted one update behind); the
        learner's win rate over their points."""
        from workers.mappo import EventBatch

        events = EventBatch.concat([c["events"] for c in collected])
        stats = self.ppo.update(events, stale=stale)
        self.updates += 1
        self.env_steps += sum(int(c["env_steps"]) for c in collected)
        self.transitions += len(events)
        w, d, l = (sum(int(c[k]) for c in collected) for k in ("wins", "draws", "losses"))
        return {**stats, "updates": self.updates, "env_steps": self.env_steps, "transitions": self.transitions,
                "points": w + d + l, "win_rate": (w + 0.5 * d) / (w + d + l) if w + d + l else None}


def remote_learner(num_cpus: float = 0, cls: type = Learner):
    """`Learner` as a Ray actor. By default it takes no CPU of its own: it runs between
    rollouts, never beside them, so the RolloutWorkers keep every core. It restarts when its
    process dies; its running task fails (no task retries) and the Coordinator re-queues the
    training job from the database."""
    import ray

    return ray.remote(num_cpus=num_cpus, max_restarts=-1, max_task_retries=0)(cls)
