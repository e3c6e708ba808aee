"""Every malformed checkpoint, through every way in (the skill, flat and high-level loaders,
`hcsp eval skill`, `hcsp eval matchup`), is one line naming the file and what is wrong: never a
traceback, never PyTorch's advice to load with weights_only=False."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from league.cli import main
from sim.errors import UserError
from sim.options import DEFAULT_POOL
from workers import checkpoint, flat, highlevel
from workers.config import PPOConfig
from workers.policy import SkillPolicy

SMALL = PPOConfig(hidden=[8])


class Foreign:
    """A class no weights-only load may build."""


def skill_file(folder: Path) -> Path:
    path = folder / "goto.pt"
    checkpoint.save(path, SkillPolicy(26, 4, SMALL), "goto", {"ppo": SMALL.model_dump()}, 0, 0.0)
    return path


def flat_file(folder: Path) -> Path:
    path, _ = flat.save(flat.state_of(flat.new_policy(0, SMALL), SMALL), folder)
    return path


def high_level_file(folder: Path) -> Path:
    path = folder / "hl.pt"
    highlevel.save(path, highlevel.HighLevelPolicy(DEFAULT_POOL.head_sizes), pool={})
    return path


VALID = {"skill": skill_file, "flat": flat_file, "high_level": high_level_file}
MANIFEST_KEYS = {"skill": ("format", "skill", "obs_dim", "act_dim", "action_layout", "config", "weights_sha256"),
                 "flat": ("format", "kind", "obs_dim", "act_dim", "ppo", "weights_sha256"),
                 "high_level": ("format", "kind", "obs_dim", "head_sizes", "hidden", "weights_sha256")}


def rewritten(path: Path, change: Callable[[dict, dict], None]) -> Path:
    """The checkpoint at ``path`` with its manifest and payload changed by ``change``."""
    payload = torch.load(path, weights_only=True)
    manifest = json.loads(payload["manifest_json"])
    change(manifest, payload)
    payload["manifest_json"] = json.dumps(manifest)
    torch.save(payload, path)
    return path


def without(key: str) -> Callable[[dict, dict], None]:
    return lambda manifest, payload: manifest.pop(key)


def bad(kind: str, how: str, folder: Path) -> Path:
    """A file that claims (or fails) to be a ``kind`` checkpoint, spoilt as ``how`` says."""
    path = folder / f"{kind}-{how}.pt"
    if how == "garbage":
        path.write_bytes(b"\x80\x04not a checkpoint at all" * 10)
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "directory":
        path.mkdir()
    elif how == "tensor":
        torch.save(torch.zeros(3), path)
    elif how == "foreign object":
        torch.save({"manifest_json": "{}", "weights": Foreign()}, path)
    elif how == "no manifest":
        torch.save({"weights": {}}, path)
    elif how == "manifest not JSON":
        torch.save({"manifest_json": "{not json", "weights": {}}, path)
    elif how == "manifest a list":
        torch.save({"manifest_json": "[1, 2]", "weights": {}}, path)
    else:
        path = VALID[kind](folder)
        if how.startswith("missing "):
            rewritten(path, without(how.removeprefix("missing ")))
        elif how == "weights a tensor":
            rewritten(path, lambda m, p: p.update(weights=torch.zeros(2)))
        elif how == "weights missing":
            rewritten(path, lambda m, p: p.pop("weights"))
        elif how == "obs_dim a string":
            rewritten(path, lambda m, p: m.update(obs_dim="many"))
        else:
            raise AssertionError(how)
    return path


COMMON = ("garbage", "empty", "directory", "tensor", "foreign object", "no manifest", "manifest not JSON",
          "manifest a list", "weights a tensor", "weights missing", "obs_dim a string")
CASES = [(kind, how) for kind in VALID for how in (*COMMON, *(f"missing {key}" for key in MANIFEST_KEYS[kind]))]


def check_message(message: str, path: Path) -> None:
    assert str(path) in message and "\n" not in message.strip(), message
    assert "weights_only" not in message and "Traceback" not in message, message


@pytest.mark.parametrize(("kind", "how"), CASES)
def test_a_malformed_checkpoint_is_one_clear_line_from_its_loader(tmp_path, kind, how):
    path = bad(kind, how, tmp_path)
    load = {"skill": checkpoint.load, "flat": flat.load, "high_level": highlevel.load}[kind]
    with pytest.raises(UserError) as caught:
        load(path)
    check_message(str(caught.value), path)


@pytest.mark.parametrize(("kind", "how"), CASES)
def test_a_malformed_checkpoint_is_one_clear_line_from_the_cli(tmp_path, capsys, kind, how):
    path = bad(kind, how, tmp_path)
    if kind == "skill":
        argv = ["eval", "skill", "goto", "--checkpoint", str(path), "--episodes", "1"]
    else:
        argv = ["eval", "matchup", str(path), "bot", "--episodes", "4", "--seeds", "1", "--games", "2",
                "--db", f"sqlite:///{tmp_path / 'league.db'}"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hcsp: error: ")
    check_message(err, path)


def test_eval_skill_ship_refuses_a_malformed_checkpoint_before_copying_it(tmp_path, capsys):
    shipped = checkpoint.SHIPPED / "goto.pt"
    before = shipped.read_bytes()
    path = bad("skill", "garbage", tmp_path)
    try:
        assert main(["eval", "skill", "goto", "--checkpoint", str(path), "--episodes", "1", "--ship"]) == 2
    finally:
        after = shipped.read_bytes()
        if after != before:
            shipped.write_bytes(before)
    assert after == before
    check_message(capsys.readouterr().err, path)
