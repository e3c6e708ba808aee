"""A file that is not a PyTorch checkpoint at all (bytes, a pickle of something else) is, on
stderr, exactly hcsp's one error line: none of PyTorch's warnings about the pickle before it. And
a Stage III refinement's corrupt resume file (OUT/last.pt) is a `UserError` naming it, as every
other checkpoint is, not a traceback."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

from sim.errors import UserError
from workers import checkpoint
from workers.stage3 import refine_skill

FOREIGN = {
    # the bytes test_malformed_checkpoints calls garbage: a pickle-protocol-4 header, then nonsense
    "garbage": b"\x80\x04not a checkpoint at all" * 10,
    "pickle of a dict": pickle.dumps({"steps": 3, "weights": [1.0, 2.0]}, protocol=4),
    "pickle of a set": pickle.dumps({1, 2, 3}, protocol=4),
    "random bytes": bytes(range(256)) * 16,
}


def hcsp(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "default"}  # every warning that is emitted is shown
    return subprocess.run([sys.executable, "-m", "league.cli", *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def one_error_line(result: subprocess.CompletedProcess[str], path: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hcsp: error: ") and path in lines[0], result.stderr
    assert "warn" not in result.stderr.lower() and "file an issue" not in result.stderr, result.stderr


@pytest.mark.parametrize("what", sorted(FOREIGN))
def test_eval_skill_of_a_foreign_file_prints_one_error_line_and_no_warning(tmp_path, what):
    (tmp_path / "garbage.pt").write_bytes(FOREIGN[what])
    result = hcsp("eval", "skill", "goto", "--checkpoint", "garbage.pt", "--episodes", "1", cwd=tmp_path)
    one_error_line(result, "garbage.pt")
    assert "is not an hcsp skill checkpoint (not a PyTorch file of plain tensors)" in result.stderr


def test_eval_matchup_of_a_foreign_file_prints_one_error_line_and_no_warning(tmp_path):
    (tmp_path / "garbage.pt").write_bytes(FOREIGN["garbage"])
    result = hcsp("eval", "matchup", "garbage.pt", "bot", "--episodes", "4", "--seeds", "1", "--games", "2",
                  "--db", f"sqlite:///{tmp_path / 'league.db'}", cwd=tmp_path)
    one_error_line(result, "garbage.pt")


def test_the_loader_itself_warns_nothing(tmp_path):
    path = tmp_path / "garbage.pt"
    path.write_bytes(FOREIGN["garbage"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(UserError, match="not an hcsp skill checkpoint"):
            checkpoint.load(path)
    assert [str(w.message) for w in caught] == []


def corrupt_resume_file(out: Path, how: str) -> Path:
    out.mkdir(parents=True)
    last = out / "last.pt"
    if how in FOREIGN:
        last.write_bytes(FOREIGN[how])
    elif how == "truncated":
        torch.save({"meta_json": json.dumps({"updates": 1})}, last)
        last.write_bytes(last.read_bytes()[:100])
    elif how == "a tensor":
        torch.save(torch.zeros(3), last)
    elif how == "no networks":
        torch.save({"skills": {"set": {}}, "meta_json": "{}"}, last)
    elif how == "another skill's":
        torch.save({"skills": {"attack": {}}, "meta_json": "{}"}, last)
    elif how == "networks of another shape":
        torch.save({"high_level": {"trunk.0.weight": torch.zeros(1)}, "skills": {"set": {}}}, last)
    else:
        raise AssertionError(how)
    return last


RESUME_CASES = ("garbage", "pickle of a dict", "random bytes", "truncated", "a tensor", "no networks",
                "another skill's", "networks of another shape")


@pytest.mark.parametrize("how", RESUME_CASES)
def test_a_corrupt_refinement_resume_file_is_one_line_naming_it(tmp_path, how):
    stage2 = checkpoint.shipped_stage2_leader()  # as test_stage3's resumed refinement
    last = corrupt_resume_file(tmp_path / "refine", how)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(UserError) as error:
            refine_skill(skills=["set"], high_level=str(stage2), opponents=[{"kind": "bot"}], weights=[1.0],
                         updates=1, checkpoint_every=1, out=tmp_path / "refine", log=lambda _: None)
    message = str(error.value)
    assert message.startswith(f"{last} is not the resume file (last.pt) of a Stage III refinement"), message
    assert "\n" not in message and "weights_only" not in message and "move it away" in message, message
    assert not [w for w in caught if "file an issue" in str(w.message)]
    assert last.read_bytes()  # left as it was, for whoever looks at it
