"""Imitation warm start for the position skills (hovers, GoTo): before PPO, the actor's mean is
fitted to the task's position controller holding the target (DAgger: the controller drives the
first round, the policy the later ones, the controller labels every state seen), so that PPO
starts from a policy that already flies to its post.

Measured: pass_hover's PPO (from receive_hover's weights) settled 0.40 m off its post, outside
the 0.3 m success radius, for 0% success, where the position controller scores 100% from the same
starts (`hcsp eval skill pass_hover`, 500 episodes).
"""

from __future__ import annotations

import numpy as np
import torch

from sim.errors import UserError
from sim.tasks import PositionTask
from workers.policy import SkillPolicy


def imitate_autopilot(task: PositionTask, policy: SkillPolicy, rounds: int, epochs: int = 4,
                      minibatch: int = 4096, lr: float = 1e-3, log=print) -> list[dict]:
    """`rounds` DAgger rounds of one episode in each of the task's worlds; returns per round the
    fit's mean squared action error and the success rate of the episodes driven that round."""
    if not isinstance(task, PositionTask):
        raise UserError(f"imitation of the position controller needs a position skill (a hover or goto); "
                        f"{task.name} is not one")
    if rounds < 1:
        raise UserError(f"imitation rounds must be at least 1, got {rounds}")
    optimizer = torch.optim.Adam(policy.actor.parameters(), lr=lr)
    generator = torch.Generator().manual_seed(0)
    seen, labels, report = [], [], []
    everyone = np.arange(task.batch)
    for round_ in range(rounds):
        obs = task.reset()
        successes, ended = 0, 0
        for _ in range(task.max_steps):
            expert = np.clip(task.hold_drone(task.trained, everyone, task.target), -1.0, 1.0)
            seen.append(obs.astype(np.float32))
            labels.append(expert.astype(np.float32))
            drive = expert if round_ == 0 else policy.act(obs, deterministic=True)[0]
            step = task.step(drive)
            successes += int(step.success[step.done].sum())
            ended += int(step.done.sum())
            obs = step.obs
        x_new = torch.as_tensor(np.concatenate(seen[-task.max_steps:]))
        policy.obs_norm.update(x_new)
        x_all = torch.as_tensor(np.concatenate(seen))
        y_all = torch.as_tensor(np.concatenate(labels))
        with torch.no_grad():
            features = policy.features(x_all)
        loss_sum, batches = 0.0, 0
        for _ in range(epochs):
            order = torch.randperm(len(x_all), generator=generator)
            for chunk in order.split(minibatch):
                mean = policy.actor(features[chunk]) + policy.action_offset
                loss = ((mean - y_all[chunk]) ** 2).mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                loss_sum, batches = loss_sum + loss.item(), batches + 1
        row = {"round": round_, "samples": len(x_all), "mse": loss_sum / batches,
               "driven_by": "controller" if round_ == 0 else "policy",
               "success_rate": successes / max(ended, 1)}
        report.append(row)
        log(f"imitation round {round_ + 1}/{rounds}: driven by the {row['driven_by']}, success "
            f"{row['success_rate']:.3f}; {row['samples']} samples, action mse {row['mse']:.5f}")
    return report
