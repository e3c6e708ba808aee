"""Training configuration: every PPO value and reward weight, validated (pydantic, TOML files).

Defaults are the paper's skill table (docs/numbers.md); a TOML file overrides any of them, and an
unknown key or a bad value is an error naming the key before anything starts.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

from pydantic import Field, ValidationError, field_validator

from sim.errors import UserError
from sim.spec import HOVER_ACTION
from sim.tomlfiles import Seed, StrictModel, problems, read_toml

# Learning rates that differ from 5e-4 in the paper's skill table.
SKILL_LR = {"receive": 1e-5, "pass": 1e-5, "pass_hover": 1e-5, "receive_hover": 1e-4}
# Bounds on a network's hidden layers, far above the paper's [256, 128, 128]: a mistyped width
# (1e8) is refused by name instead of allocating until memory runs out.
MAX_WIDTH, MAX_LAYERS = 4096, 8
Width = Annotated[int, Field(ge=1, le=MAX_WIDTH)]


class _Strict(StrictModel):
    """No unknown key, finite floats, 64-bit integers (`sim.tomlfiles.StrictModel`)."""


class PPOConfig(_Strict):
    hidden: list[Width] = Field([256, 128, 128], min_length=1, max_length=MAX_LAYERS)
    layer_norm: bool = True
    actor_lr: float = Field(5e-4, gt=0)
    critic_lr: float = Field(5e-4, gt=0)
    rollout_steps: int = Field(64, ge=1)  # steps per env per update
    minibatches: int = Field(16, ge=1)
    epochs: int = Field(4, ge=1)
    clip: float = Field(0.1, gt=0)
    gamma: float = Field(0.995, gt=0, le=1)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    entropy: float = Field(0.001, ge=0)
    max_grad_norm: float = Field(10.0, gt=0)
    value_coef: float = Field(1.0, gt=0)
    init_std: float = Field(0.3, gt=0)
    action_offset: float = HOVER_ACTION  # added to the mean: an untrained policy starts at hover thrust
    obs_clip: float = Field(10.0, gt=0)


class SkillTrainConfig(_Strict):
    envs: int = Field(512, ge=1, le=65_536)  # worlds in memory at once
    seed: Seed = 0
    threads: int | None = Field(None, ge=1)  # MuJoCo threads; None: the CPU count
    # One torch thread: with more, torch and the MuJoCo threads fight over the cores (measured 6x
    # slower inference on 2 busy cores).
    torch_threads: int = Field(1, ge=1)
    # Overlap each PPO update with the next rollout's collection, on a thread of its own (and a
    # core: MuJoCo then gets one thread fewer). A rollout is then collected by the policy from
    # before the last update (one update stale); its update clips around the current policy and
    # weights each sample by current / acting probability (`PPO.update_samples`, stale).
    overlap: bool = True
    checkpoint_every_s: float = Field(180.0, gt=0)
    ppo: PPOConfig = PPOConfig()
    rewards: dict[str, float] = {}
    partners: dict[str, str] = {}  # frozen skill name -> checkpoint path (default: the shipped one)
    # A checkpoint of any skill with the same observation layout to start from (a warm start:
    # the hovers from serve_hover); used only when OUT holds no checkpoint to resume.
    init_from: str | None = None
    # Position skills only: DAgger rounds of imitating the position controller before PPO
    # (workers/imitation.py); used only when OUT holds no checkpoint to resume. 0: none.
    imitate_rounds: int = Field(0, ge=0)

    @field_validator("partners")
    @classmethod
    def _known_partners(cls, partners: dict[str, str]) -> dict[str, str]:
        from sim.tasks import TASKS  # the skill tasks (MuJoCo): read only when partners are named

        if unknown := sorted(set(partners) - set(TASKS)):
            raise ValueError(f"unknown skill {', '.join(map(repr, unknown))}; skills: {', '.join(TASKS)}")
        return partners

    def sim_threads(self) -> int:
        """MuJoCo threads: `threads`, else the CPU count, less the core an overlapped update takes."""
        if self.threads:
            return self.threads
        cpus = os.cpu_count() or 1
        return max(1, cpus - 1) if self.overlap else cpus


def default_config(skill: str) -> SkillTrainConfig:
    config = SkillTrainConfig()
    if skill in SKILL_LR:
        config.ppo.actor_lr = config.ppo.critic_lr = SKILL_LR[skill]
    return config


def load_config(skill: str, path: str | Path | None) -> SkillTrainConfig:
    """The skill's defaults, overridden by the TOML file at `path`."""
    base = default_config(skill).model_dump()
    if path is None:
        return SkillTrainConfig.model_validate(base)
    data = read_toml(path)
    merged = {**base, **data, "ppo": {**base["ppo"], **data.get("ppo", {})}}
    try:
        return SkillTrainConfig.model_validate(merged)
    except ValidationError as exc:
        raise UserError(f"{path}: {problems(exc)}") from None
