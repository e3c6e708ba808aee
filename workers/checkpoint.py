"""Skill checkpoints: weights plus a manifest, loaded with `torch.load(weights_only=True)`.

A checkpoint is one file holding {"manifest": {...}, "weights": state_dict} and, for resuming,
"trainer": optimizer state and counters. The manifest says what the weights are (skill, the
observation and action layout, config, steps, wall time, the weights' sha256, code version);
loading checks the layout, so a checkpoint of another skill or shape is refused by name.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import struct
import subprocess
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, ValidationError

from sim.errors import UserError
from sim.tasks import task_class
from sim.tomlfiles import problems
from workers.config import PPOConfig
from workers.policy import SkillPolicy

FORMAT = 1
ACTION_LAYOUT = "prt4"
REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "checkpoints" / "skills"
MANIFEST = SHIPPED / "manifest.json"


def code_version() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        digest.update(key.encode())
        digest.update(state_dict[key].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def atomic_torch_save(payload: dict[str, Any], path: str | Path) -> Path:
    """torch.save through a temporary file and a rename: a crash mid-write leaves the previous file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Writes text through a temporary file and a rename, as `atomic_torch_save`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def store_file(path: str | Path, folder: str | Path) -> tuple[Path, str]:
    """Copies a file as FOLDER/<sha256 of its bytes>.pt (as `save_content_addressed` stores a
    payload); returns the stored path and sha256."""
    data = Path(path).read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    target = Path(folder) / f"{sha}.pt"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_suffix(".pt.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, target)
    return target, sha


def save_content_addressed(payload: dict[str, Any], folder: str | Path) -> tuple[Path, str]:
    """Stores a checkpoint payload as FOLDER/<sha256 of its bytes>.pt (the same bytes give the same
    file, so storing twice is harmless); returns its path and sha256."""
    buffer = io.BytesIO()  # in memory: torch.save into a file writes its name into the archive
    torch.save(payload, buffer)
    data = buffer.getvalue()
    sha = hashlib.sha256(data).hexdigest()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{sha}.pt"
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)  # atomic: a reader never sees half a checkpoint
    return path, sha


def save(path: str | Path, policy: SkillPolicy, skill: str, config: dict, steps: int, wall_time_s: float,
         chained_with: list[dict] | None = None, trainer: dict | None = None) -> dict:
    """Writes atomically (a crash mid-write leaves the previous file); returns the manifest."""
    weights = policy.state_dict()
    manifest = {
        "format": FORMAT,
        "skill": skill,
        "obs_dim": policy.obs_dim,
        "act_dim": policy.act_dim,
        "action_layout": ACTION_LAYOUT,
        "config": config,
        "steps": int(steps),
        "wall_time_s": float(wall_time_s),
        "weights_sha256": weights_sha256(weights),
        "code_version": code_version(),
        "chained_with": chained_with or [],
    }
    payload: dict[str, Any] = {"manifest_json": json.dumps(manifest), "weights": weights}
    if trainer is not None:
        payload["trainer"] = trainer
    atomic_torch_save(payload, path)
    return manifest


class _Manifest(BaseModel):
    """The manifest keys a loader reads (others are kept as they are)."""

    model_config = ConfigDict(extra="allow")
    format: int
    obs_dim: int
    weights_sha256: str


class _SkillConfig(BaseModel):
    model_config = ConfigDict(extra="allow")
    ppo: PPOConfig = PPOConfig()


class SkillManifest(_Manifest):
    skill: str
    act_dim: int
    action_layout: str
    config: _SkillConfig


class FlatManifest(_Manifest):
    kind: Literal["flat"]
    act_dim: int
    ppo: PPOConfig


class HighLevelManifest(_Manifest):
    kind: Literal["high_level"]
    head_sizes: list[int]
    hidden: list[int]


MANIFESTS = {"skill": SkillManifest, "flat": FlatManifest, "high_level": HighLevelManifest}
KIND_NAMES = {"skill": "skill", "flat": "flat policy", "high_level": "high-level policy"}


def checkpoint_file(path: str | Path) -> Path:
    """``path``, which must be a file; a missing path or a directory is a `UserError` naming it (a
    relative one with the working directory it was looked for in: the league database keeps
    locations relative to the repository's root, league.store.locations)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path} is a directory, not a checkpoint file")
    if not path.is_file():
        where = "" if path.is_absolute() else f" (looked for in {Path.cwd()}: run hcsp from the repository's root)"
        raise UserError(f"checkpoint not found: {path}{where}")
    return path


def load_file(path: str | Path, what: str) -> Any:
    """What the PyTorch file at ``path`` holds, loaded with `weights_only=True` onto the CPU. A
    missing path, a directory, or a file that is not a PyTorch file of plain tensors is a one-line
    `UserError` naming it as not ``what`` (e.g. "an hcsp skill checkpoint"). PyTorch's warnings
    while it reads a foreign file (a pickle of another protocol, "please file an issue") are not
    shown: the error says what is wrong, and a file that loads needs no warning."""
    path = checkpoint_file(path)
    try:  # (PyTorch's own message suggests weights_only=False: never passed on)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, ValueError, EOFError, TypeError, IndexError, KeyError, AttributeError, OSError,
            pickle.UnpicklingError, zipfile.BadZipFile, struct.error, RecursionError, MemoryError, OverflowError):
        raise UserError(f"{path} is not {what} (not a PyTorch file of plain tensors)") from None


def read_manifest(path: str | Path, kind: str | None = None) -> tuple[dict, dict]:
    """The manifest and payload of an hcsp checkpoint file (skill, flat or high level), loaded with
    `weights_only=True`, its weights a table of named tensors. With ``kind``, the checkpoint must
    be of that kind, and its manifest must hold every key that kind's loader reads, of the right
    type. A missing, foreign or malformed file is a one-line `UserError` naming it."""
    path = checkpoint_file(path)
    what = f"{KIND_NAMES[kind]} " if kind else ""
    payload = load_file(path, f"an hcsp {what}checkpoint")
    if not isinstance(payload, dict) or not isinstance(payload.get("manifest_json"), str):
        raise UserError(f"{path} is not an hcsp {what}checkpoint (it has no JSON manifest)")
    try:
        manifest = json.loads(payload["manifest_json"])
    except ValueError:
        raise UserError(f"{path} is not an hcsp {what}checkpoint (its manifest is not JSON)") from None
    if not isinstance(manifest, dict):
        raise UserError(f"{path} is not an hcsp {what}checkpoint (its manifest is not an object)")
    weights = payload.get("weights")
    if not isinstance(weights, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                for k, v in weights.items()):
        raise UserError(f"{path} is not an hcsp {what}checkpoint (its weights are not a table of named tensors)")
    if kind is not None:
        found = checkpoint_kind(manifest)
        if found != kind:
            named = f"a {found!r} checkpoint" if found in MANIFESTS else "a checkpoint whose manifest names no kind"
            raise UserError(f"{path}: {named}, not a {KIND_NAMES[kind]}")
        try:
            MANIFESTS[kind].model_validate(manifest)
        except ValidationError as exc:
            raise UserError(f"{path}: not a valid {KIND_NAMES[kind]} checkpoint: its manifest's "
                            f"{problems(exc)}") from None
    return manifest, payload


def checkpoint_kind(manifest: dict) -> str:
    """skill, flat or high_level (skill checkpoints name their skill and no kind)."""
    return manifest.get("kind", "skill" if "skill" in manifest else "unknown")


def load(path: str | Path, skill: str | None = None) -> tuple[SkillPolicy, dict, dict | None]:
    """The policy, its manifest and the trainer state (None if absent); refuses a wrong layout."""
    manifest, payload = read_manifest(path, "skill")
    if manifest["format"] != FORMAT:
        raise UserError(f"{path}: checkpoint format {manifest['format']!r}, this code reads {FORMAT}")
    if skill is not None and manifest["skill"] != skill:
        raise UserError(f"{path} is a checkpoint of skill {manifest['skill']!r}, not {skill!r}")
    expected = task_class(manifest["skill"]).obs_dim
    if manifest["obs_dim"] != expected or manifest["act_dim"] != 4 or manifest["action_layout"] != ACTION_LAYOUT:
        raise UserError(
            f"{path}: layout obs {manifest['obs_dim']} / act {manifest['act_dim']} {manifest['action_layout']}, "
            f"but skill {manifest['skill']!r} needs obs {expected} / act 4 {ACTION_LAYOUT}"
        )
    ppo = PPOConfig.model_validate(manifest["config"].get("ppo", {}))
    policy = SkillPolicy(manifest["obs_dim"], manifest["act_dim"], ppo)
    try:
        policy.load_state_dict(payload["weights"])
    except RuntimeError as exc:
        raise UserError(f"{path}: weights do not fit the declared network: {exc}") from None
    if weights_sha256(policy.state_dict()) != manifest["weights_sha256"]:
        raise UserError(f"{path}: weights do not match their recorded sha256 (corrupted file?)")
    return policy, manifest, payload.get("trainer")


def shipped_manifest() -> dict:
    if not MANIFEST.exists():
        return {"skills": {}}
    return json.loads(MANIFEST.read_text())


def shipped_checkpoint(skill: str) -> Path:
    entry = shipped_manifest()["skills"].get(skill)
    if entry is None:
        raise UserError(f"no shipped checkpoint for skill {skill!r} in {MANIFEST}; train it first "
                        f"(hcsp train skill {skill}) or name one in the config's [partners]")
    return REPO / entry["checkpoint"]


def shipped_stage2_leader() -> Path:
    """The high-level checkpoint of the shipped Stage II population's member of the largest weight
    (the newest on a tie): the network the benches and Stage III's tests refine from."""
    folder = REPO / "checkpoints" / "league" / "stage2"
    members = json.loads((folder / "population.json").read_text())["members"]
    k = max(range(len(members)), key=lambda i: (float(members[i]["weight"]), i))
    return folder / members[k]["checkpoint"]


def record_shipped(skill: str, checkpoint: Path, entry: dict) -> None:
    """Adds or replaces the manifest entry of a shipped skill (atomic write)."""
    manifest = shipped_manifest()
    rel = checkpoint.resolve().relative_to(REPO)
    manifest["skills"][skill] = {"checkpoint": str(rel), "sha256": file_sha256(checkpoint), **entry}
    MANIFEST.parent.mkdir(parents=True, exist_ok=True)
    tmp = MANIFEST.with_suffix(".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, MANIFEST)
