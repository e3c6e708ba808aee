"""Flat policies (the baselines of docs/numbers.md): one network per team, shared by its three drones.

Each drone sees its team's 100-dim high-level observation (team frame) and the one-hot of its
role [FirstPass, SecPass, Att] (as `sim.pettingzoo_env` has it) and outputs its PRT action. The
network is a `SkillPolicy` (Gaussian MLP with normalisers), so PPO trains it unchanged.

A flat policy travels as a `PolicyState` (its PPO config and weights: what the object store
carries) and is stored as a checkpoint named by the sha256 of its bytes under the run's artifact
folder (`ARTIFACT/flat/<sha256>.pt`), registered in the league database by that path and hash.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import torch

from sim.errors import UserError
from sim.observations import HIGH_LEVEL, TeamView, high_level_obs
from sim.spec import ROLES
from workers.checkpoint import (
    checkpoint_file,
    code_version,
    file_sha256,
    read_manifest,
    save_content_addressed,
    weights_sha256,
)
from workers.config import PPOConfig
from workers.policy import SkillPolicy

KIND = "flat"
FORMAT = 1
OBS_DIM = HIGH_LEVEL + len(ROLES)  # 103
ACT_DIM = 4
TEAM = len(ROLES)
ROLE_ONE_HOT = np.eye(TEAM)  # (3, 3): row r is role r's one-hot


class PolicyState(TypedDict):
    ppo: dict[str, Any]
    weights: dict[str, torch.Tensor]


def drone_obs(view: TeamView) -> np.ndarray:
    """(B, 2, 3, 103): per team (axis 1) and role (axis 2), the team's observation + role one-hot."""
    team = high_level_obs(view)  # (B, 2, 100)
    batch = team.shape[0]
    roles = np.broadcast_to(ROLE_ONE_HOT, (batch, 2, TEAM, TEAM))
    return np.concatenate([np.broadcast_to(team[:, :, None, :], (batch, 2, TEAM, HIGH_LEVEL)), roles], axis=-1)


def new_policy(seed: int, ppo: PPOConfig | None = None) -> SkillPolicy:
    """A randomly initialised flat policy (an untrained one hovers, as skills do)."""
    torch.manual_seed(seed)
    return SkillPolicy(OBS_DIM, ACT_DIM, ppo or PPOConfig())


def state_of(policy: SkillPolicy, ppo: PPOConfig) -> PolicyState:
    return {"ppo": ppo.model_dump(), "weights": {k: v.detach().clone() for k, v in policy.state_dict().items()}}


def from_state(state: PolicyState) -> SkillPolicy:
    policy = SkillPolicy(OBS_DIM, ACT_DIM, PPOConfig.model_validate(state["ppo"]))
    policy.load_state_dict(state["weights"])
    return policy.eval()


def save(state: PolicyState, artifact_dir: str | Path, meta: dict[str, Any] | None = None) -> tuple[Path, str]:
    """Store a checkpoint content-addressed; returns its path and sha256 (the same bytes give the
    same file, so storing twice is harmless)."""
    manifest = {"format": FORMAT, "kind": KIND, "obs_dim": OBS_DIM, "act_dim": ACT_DIM, "ppo": state["ppo"],
                "weights_sha256": weights_sha256(state["weights"]), "code_version": code_version(),
                "meta": meta or {}}
    payload = {"manifest_json": json.dumps(manifest, sort_keys=True), "weights": state["weights"]}
    return save_content_addressed(payload, Path(artifact_dir) / KIND)


def load(path: str | Path, sha256: str | None = None) -> PolicyState:
    """The policy state in a flat checkpoint; refuses another kind, a bad layout or a wrong hash."""
    path = checkpoint_file(path)
    if sha256 is not None and file_sha256(path) != sha256:
        raise UserError(f"{path}: sha256 differs from the registered {sha256} (file changed or corrupted)")
    manifest, payload = read_manifest(path, KIND)
    if manifest["format"] != FORMAT:
        raise UserError(f"{path}: flat policy checkpoint format {manifest['format']!r}, this code reads {FORMAT}")
    if (manifest["obs_dim"], manifest["act_dim"]) != (OBS_DIM, ACT_DIM):
        raise UserError(f"{path}: layout obs {manifest['obs_dim']} / act {manifest['act_dim']}, "
                        f"a flat policy needs obs {OBS_DIM} / act {ACT_DIM}")
    state: PolicyState = {"ppo": manifest["ppo"], "weights": payload["weights"]}
    try:
        from_state(state)
    except RuntimeError as exc:
        raise UserError(f"{path}: weights do not fit the declared network: {exc}") from None
    if weights_sha256(state["weights"]) != manifest["weights_sha256"]:
        raise UserError(f"{path}: weights do not match their recorded sha256 (corrupted file?)")
    return state
