"""The learned high level's network and its checkpoints (docs/observations.md; trained in Stage II).

One centralised policy per team: a shared MLP trunk [256, 128, 128] over the 100-dim team
observation feeds one categorical head per role (sizes from the skill pool it was built for:
6, 3, 4 for the shipped pool), beside a centralised critic. A checkpoint is one file holding
{"manifest_json", "weights"}, loaded with `weights_only=True`; its manifest says it is a
`high_level` policy, its head sizes and hidden sizes, and the skill pool it plays (each skill by
sha256), so that a checkpoint built for another pool is refused by name.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sim.errors import UserError
from sim.observations import HIGH_LEVEL
from workers import checkpoint
from workers.checkpoint import code_version, weights_sha256
from workers.policy import RunningNorm, mlp

KIND = "high_level"
FORMAT = 1
HIDDEN = (256, 128, 128)


class HighLevelPolicy(nn.Module):
    def __init__(self, head_sizes: tuple[int, ...] = (6, 3, 4), hidden: tuple[int, ...] = HIDDEN,
                 obs_dim: int = HIGH_LEVEL) -> None:
        super().__init__()
        self.head_sizes, self.hidden, self.obs_dim = tuple(head_sizes), tuple(hidden), obs_dim
        self.trunk = nn.Sequential(mlp(obs_dim, list(hidden[:-1]), hidden[-1], layer_norm=True), nn.ELU())
        self.heads = nn.ModuleList(nn.Linear(hidden[-1], k) for k in head_sizes)
        self.critic = mlp(obs_dim, list(hidden), 1, layer_norm=True)
        self.obs_norm = RunningNorm(obs_dim)
        self.value_norm = RunningNorm(1)
        with torch.no_grad():  # near-uniform choices at the start
            for head in self.heads:
                head.weight.mul_(0.01)
                head.bias.zero_()

    def grown(self, head_sizes: tuple[int, ...]) -> HighLevelPolicy:
        """A copy for larger heads (a grown skill pool): every weight copied, and each new option's
        head row (weights and bias) the mean of that head's old rows (the paper's copy-and-average
        initialisation)."""
        if len(head_sizes) != len(self.head_sizes) or any(n < k for n, k in zip(head_sizes, self.head_sizes,
                                                                                 strict=True)):
            raise UserError(f"heads {list(head_sizes)} do not extend {list(self.head_sizes)}")
        out = HighLevelPolicy(tuple(head_sizes), self.hidden, self.obs_dim)
        state = self.state_dict()
        with torch.no_grad():
            for i, (old, new) in enumerate(zip(self.heads, out.heads, strict=True)):
                k = old.out_features
                weight, bias = old.weight, old.bias
                grown_w = torch.cat([weight, weight.mean(0, keepdim=True).expand(new.out_features - k, -1)])
                grown_b = torch.cat([bias, bias.mean().expand(new.out_features - k)])
                state[f"heads.{i}.weight"], state[f"heads.{i}.bias"] = grown_w, grown_b
        out.load_state_dict(state)
        return out

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.obs_norm.normalize(obs).clamp(-10.0, 10.0)

    def heads_of(self, obs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Normalised features and each head's logits, for raw observations (N, 100): one trunk pass."""
        x = self.features(obs)
        z = self.trunk(x)
        return x, [head(z) for head in self.heads]

    def logits(self, obs: torch.Tensor) -> list[torch.Tensor]:
        return self.heads_of(obs)[1]

    def _scored(self, x: torch.Tensor, logits: list[torch.Tensor], actions: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        dists = [torch.distributions.Categorical(logits=z) for z in logits]
        logp = sum(d.log_prob(actions[:, k]) for k, d in enumerate(dists))
        entropy = sum(d.entropy() for d in dists)
        return logp, entropy, self.critic(x).squeeze(-1)

    def evaluate(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For the update: log-probabilities of `actions` (N, heads) summed over heads, the heads'
        summed entropy, and the normalised value, for raw observations (N, 100)."""
        return self._scored(*self.heads_of(obs), actions)

    def _denormalised(self, value: torch.Tensor) -> np.ndarray:
        return self.value_norm.denormalize(value.unsqueeze(-1).to(torch.float64)).squeeze(-1).numpy()

    @torch.no_grad()
    def score(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Log-probabilities (N,) of given choices (N, heads) and the denormalised values (N,)."""
        logp, _, value = self.evaluate(torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(actions))
        return logp.numpy(), self._denormalised(value)

    @torch.no_grad()
    def act(self, obs: np.ndarray, generator: torch.Generator | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For collection: sampled choices (N, heads), their log-probabilities (N,) and the
        denormalised values (N,)."""
        x, logits = self.heads_of(torch.as_tensor(obs, dtype=torch.float32))
        picks = _sample(logits, generator)
        logp, _, value = self._scored(x, logits, picks)
        return picks.numpy().astype(np.int64), logp.numpy(), self._denormalised(value)

    @torch.no_grad()
    def values(self, obs: np.ndarray) -> np.ndarray:
        x = self.features(torch.as_tensor(obs, dtype=torch.float32))
        return self._denormalised(self.critic(x).squeeze(-1))

    @torch.no_grad()
    def choose(self, obs: np.ndarray, deterministic: bool = False,
               generator: torch.Generator | None = None) -> np.ndarray:
        """(N, heads) option indices for team observations (N, 100)."""
        logits = self.logits(torch.as_tensor(obs, dtype=torch.float32))
        picks = torch.stack([z.argmax(-1) for z in logits], -1) if deterministic else _sample(logits, generator)
        return picks.numpy().astype(np.int64)


def _sample(logits: list[torch.Tensor], generator: torch.Generator | None) -> torch.Tensor:
    """(N, heads) one draw per head from its softmax."""
    return torch.stack([torch.multinomial(torch.softmax(z, -1), 1, generator=generator).squeeze(-1)
                        for z in logits], -1)


def _payload(policy: HighLevelPolicy, pool: dict[str, Any], meta: dict[str, Any] | None) -> tuple[dict, dict]:
    weights = policy.state_dict()
    manifest = {"format": FORMAT, "kind": KIND, "obs_dim": policy.obs_dim, "head_sizes": list(policy.head_sizes),
                "hidden": list(policy.hidden), "pool": pool, "weights_sha256": weights_sha256(weights),
                "code_version": code_version(), "meta": meta or {}}
    return {"manifest_json": json.dumps(manifest, sort_keys=True), "weights": weights}, manifest


def save(path: str | Path, policy: HighLevelPolicy, pool: dict[str, Any], meta: dict[str, Any] | None = None) -> dict:
    """Writes a high-level checkpoint atomically; `pool` names the skill pool (options and sha256s)."""
    payload, manifest = _payload(policy, pool, meta)
    checkpoint.atomic_torch_save(payload, path)
    return manifest


def save_content_addressed(policy: HighLevelPolicy, artifact_dir: str | Path, pool: dict[str, Any],
                           meta: dict[str, Any] | None = None) -> tuple[Path, str]:
    """Stores a checkpoint as ARTIFACTS/high_level/<sha256>.pt (the same bytes, the same file);
    returns its path and sha256."""
    payload, _ = _payload(policy, pool, meta)
    return checkpoint.save_content_addressed(payload, Path(artifact_dir) / KIND)


def load(path: str | Path, head_sizes: tuple[int, ...] | None = None) -> tuple[HighLevelPolicy, dict]:
    """A high-level policy and its manifest; refuses another kind, or other head sizes when given."""
    manifest, payload = checkpoint.read_manifest(path, KIND)
    if manifest["format"] != FORMAT:
        raise UserError(f"{path}: high-level policy checkpoint format {manifest['format']!r}, this code reads {FORMAT}")
    try:
        policy = HighLevelPolicy(tuple(manifest["head_sizes"]), tuple(manifest["hidden"]), manifest["obs_dim"])
        policy.load_state_dict(payload["weights"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise UserError(f"{path}: the weights do not fit the declared high-level network ({exc})") from None
    if weights_sha256(policy.state_dict()) != manifest["weights_sha256"]:
        raise UserError(f"{path}: weights do not match their recorded sha256 (corrupted file?)")
    if head_sizes is not None and tuple(manifest["head_sizes"]) != tuple(head_sizes):
        raise UserError(f"{path}: built for heads {manifest['head_sizes']}, the skill pool has {list(head_sizes)}")
    return policy.eval(), manifest
