"""The shipped skill checkpoints: they load, keep their chain, and still succeed as recorded."""

import pytest

from workers import checkpoint
from workers.skills import evaluate_skill

MANIFEST = checkpoint.shipped_manifest()["skills"]
REQUIRED = ("goto", "serve", "serve_hover", "receive", "receive_hover", "set", "set_hover", "attack", "attack_hover",
            "pass", "pass_hover")


def test_all_eleven_stage_one_skills_are_shipped():
    assert set(REQUIRED) <= set(MANIFEST)
    for name in REQUIRED:
        entry = MANIFEST[name]
        assert entry["eval_episodes"] == 500
        assert checkpoint.file_sha256(checkpoint.REPO / entry["checkpoint"]) == entry["sha256"]


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_shipped_chains_name_the_shipped_partners(name):
    for partner in MANIFEST[name]["chained_with"]:
        assert partner["sha256"] == MANIFEST[partner["skill"]]["sha256"], (name, partner["skill"])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_shipped_checkpoint_reaches_nine_tenths_of_its_recorded_success(name):
    entry = MANIFEST[name]
    result = evaluate_skill(name, checkpoint.REPO / entry["checkpoint"], episodes=50, seed=12345, bank_size=256)
    assert result["success_rate"] >= 0.9 * entry["success_rate"], result


@pytest.mark.slow
def test_eval_chain_reports_each_link_with_the_shipped_skills():
    import json
    import subprocess
    import sys

    command = ["eval", "chain", "--episodes", "16", "--seed", "3", "--bank-size", "64", "--json"]
    out = subprocess.run([sys.executable, "-m", "league.cli", *command], capture_output=True, text=True, check=True,
                         cwd=checkpoint.REPO)
    result = json.loads(out.stdout)
    assert result["episodes"] == 16 and sum(result["endings"].values()) == 16
    assert [link for link in result["links"]] == ["receive", "set", "attack"]
    assert result["links"]["receive"]["given_previous"] == 16
    assert {s["skill"] for s in result["skills"]} == {"serve", "receive", "receive_hover", "set", "set_hover",
                                                       "attack", "attack_hover"}
    for identity in result["skills"]:
        assert identity["sha256"] == MANIFEST[identity["skill"]]["sha256"]


@pytest.mark.slow
def test_eval_chain_from_the_other_teams_attack_plays_our_pass_first():
    import json
    import subprocess
    import sys

    command = ["eval", "chain", "--from", "attack", "--episodes", "8", "--seed", "3", "--bank-size", "64", "--json"]
    out = subprocess.run([sys.executable, "-m", "league.cli", *command], capture_output=True, text=True, check=True,
                         cwd=checkpoint.REPO)
    result = json.loads(out.stdout)
    assert result["opening"] == "attack" and list(result["links"]) == ["pass", "set", "attack"]
    assert result["links"]["pass"]["given_previous"] == 8 and sum(result["endings"].values()) == 8
    assert {s["skill"] for s in result["skills"]} == {"attack", "set", "receive", "serve", "pass", "pass_hover",
                                                       "set_hover", "attack_hover"}
    bad = subprocess.run([sys.executable, "-m", "league.cli", "eval", "chain", "--from", "block"],
                         capture_output=True, text=True, cwd=checkpoint.REPO)
    assert bad.returncode == 2 and "invalid choice: 'block'" in bad.stderr


def test_serve_and_attack_count_their_legal_hits_landing_in_the_other_court():
    """In court: a success, or for Attack a ball landed in on the side it was not asked for; a
    skill that keeps the ball on its own side has no such rate."""
    for name, names in (("attack", ("success", "wrong_side")), ("serve", ("success",))):
        result = evaluate_skill(name, checkpoint.shipped_checkpoint(name), episodes=16, seed=3, bank_size=32)
        assert result["in_court_rate"] == sum(result["failures"].get(n, 0) for n in names) / 16
        assert result["in_court_rate"] >= result["success_rate"] > 0.5
    assert evaluate_skill("goto", checkpoint.shipped_checkpoint("goto"), episodes=4, seed=3)["in_court_rate"] is None
