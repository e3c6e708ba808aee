"""Stage II's learner: event transitions (sample reallocation), their GAE, collection in the live
game, and a short training run that resumes and plays as a matchup side."""

import json

import numpy as np
import pytest
import torch

from league.cli import main
from workers import highlevel
from workers.highlevel import HighLevelPolicy
from workers.mappo import HighLevelPPO, PendingTransitions, event_gae
from workers.rollout import Rollouts


def test_pending_transitions_sum_rewards_between_decisions_and_chain_them():
    gamma = 0.9
    pending = PendingTransitions(2, gamma)
    obs, act = np.zeros((1, 100)), np.zeros((1, 3), dtype=np.int64)
    pending.decide(np.array([0]), obs, act, np.array([-1.0]), np.array([5.0]))
    for r in (1.0, 2.0, 3.0):  # three control steps until seat 0's next decision
        pending.add_reward(np.array([0, 1]), np.array([r, 100.0]))
    pending.decide(np.array([0]), obs, act, np.array([-1.0]), np.array([7.0]))
    pending.add_reward(np.array([0]), np.array([10.0]))
    pending.end_points(np.array([0]))  # the point ends: no bootstrap
    pending.decide(np.array([0]), obs, act, np.array([-1.0]), np.array([1.0]))
    pending.add_reward(np.array([0]), np.array([4.0]))
    batch = pending.cut(np.array([2.0, 0.0])).arrays()  # cut: bootstrap from the seat's value
    assert len(batch["obs"]) == 3  # seat 1 never decided: its steps are no transitions
    np.testing.assert_allclose(batch["rewards"], [1 + 2 * gamma + 3 * gamma**2, 10.0, 4.0])
    np.testing.assert_allclose(batch["discounts"], [gamma**3, 0.0, gamma])
    np.testing.assert_allclose(batch["next_values"], [7.0, 0.0, 2.0])
    assert batch["next_index"].tolist() == [1, -1, -1]


def test_event_gae_follows_each_seats_chain():
    batch = {"rewards": np.array([1.0, 2.0, 3.0]), "values": np.array([0.5, 1.0, 0.0]),
             "discounts": np.array([0.8, 0.0, 0.9]), "next_values": np.array([1.0, 0.0, 4.0]),
             "next_index": np.array([1, -1, -1])}
    adv, ret = event_gae(batch, lam=0.5)
    d1 = 2.0 - 1.0
    d0 = 1.0 + 0.8 * 1.0 - 0.5
    d2 = 3.0 + 0.9 * 4.0 - 0.0
    np.testing.assert_allclose(adv, [d0 + 0.8 * 0.5 * d1, d1, d2])
    np.testing.assert_allclose(ret, adv + batch["values"])


@pytest.fixture(scope="module")
def rollouts():
    torch.set_num_threads(1)
    return Rollouts(8, nthread=1)


def _state(policy):
    return {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}


def test_collection_gives_one_transition_per_decision_unless_reallocation_is_off(rollouts):
    policy = HighLevelPolicy()
    steps = 120
    before = rollouts.controller().decisions
    got = rollouts.collect_high_level(_state(policy), [{"kind": "random"}], [1.0], steps, seed=3, reset=True)
    decided = rollouts.controller().decisions - before  # both seats of every game with an event
    events = got["events"].arrays()
    assert 0 < len(events["obs"]) < 0.25 * steps * 8  # events, not 50 Hz steps
    assert len(events["obs"]) == decided // 2  # the learner's half of the decisions
    assert got["wins"] + got["draws"] + got["losses"] > 0
    assert ((events["discounts"] > 0) | (events["next_index"] < 0)).all()
    assert (events["discounts"] <= 1.0).all() and (events["discounts"] < 0.995).any()  # spans of several steps
    flat = rollouts.collect_high_level(_state(policy), [{"kind": "random"}], [1.0], 30, seed=4, reset=True,
                                       reallocation=False)
    assert len(flat["events"]) == 30 * 8  # every control step of every game
    update = HighLevelPPO(policy).update(got["events"])
    assert np.isfinite([update["policy_loss"], update["value_loss"]]).all()


def test_without_reallocation_a_step_between_events_carries_the_held_choice_or_an_ignored_draw(rollouts):
    policy = HighLevelPolicy()

    def off(choices):
        got = rollouts.collect_high_level(_state(policy), [{"kind": "random"}], [1.0], 60, seed=5, reset=True,
                                          reallocation=False, off_choices=choices)
        return got, got["events"].arrays()

    held, held_events = off("held")
    sampled, sampled_events = off("sampled")
    # the same games: the draws between events never reach them
    assert (held["wins"], held["draws"], held["losses"]) == (sampled["wins"], sampled["draws"], sampled["losses"])
    assert np.array_equal(held_events["obs"], sampled_events["obs"])
    same = (held_events["actions"] == sampled_events["actions"]).all(axis=1)
    assert len(same) == 60 * 8 and 0 < same.mean() < 0.5  # the decisions agree, the draws mostly not
    rows = held_events["actions"].reshape(60, 8, -1)  # step-major: a held choice changes only at a decision
    assert (rows[1:] != rows[:-1]).any(axis=2).mean() < 0.2


def test_opponents_live_as_long_as_their_games_across_collection_calls(rollouts):
    """The Bot alternates its attack side per seat; built afresh for every call (every update), it
    would restart its alternation each time, a Bot no matchup plays."""
    policy = HighLevelPolicy()
    rollouts.collect_high_level(_state(policy), [{"kind": "bot"}], [1.0], 400, seed=5, reset=True)
    bot = rollouts._train["others"][0]
    before = bot.attacks.copy()
    for k in range(2):
        rollouts.collect_high_level(_state(policy), [{"kind": "bot"}], [1.0], 400, seed=6 + k, reset=False)
    assert rollouts._train["others"][0] is bot
    grown = bot.attacks[: before.size] - before
    assert (grown >= 0).all() and grown.sum() > 0  # its attacks go on being counted
    rollouts.collect_high_level(_state(policy), [{"kind": "random"}], [1.0], 10, seed=8, reset=False)
    assert rollouts._train["others"][0] is not bot  # other opponents are built for them
    rollouts.collect_high_level(_state(policy), [{"kind": "bot"}], [1.0], 10, seed=9, reset=True)
    assert rollouts._train["others"][0] is not bot


def test_training_writes_a_checkpoint_resumes_and_plays_as_a_side(tmp_path, capsys):
    out = tmp_path / "hl"
    args = ["train", "high-level", "--opponent", "random", "--opponent", "bot", "--steps", "800", "--games", "4",
            "--rollout-steps", "100", "--out", str(out)]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["steps"] == 800 and first["transitions"] > 0
    assert len((out / "progress.jsonl").read_text().splitlines()) == 2
    policy, manifest = highlevel.load(out / "last.pt")
    assert manifest["kind"] == "high_level" and manifest["meta"]["opponents"] == [{"kind": "random"}, {"kind": "bot"}]
    assert {s["skill"] for s in manifest["pool"]["skills"]} >= {"serve", "receive", "set", "attack", "pass"}
    assert main([*args[:6], "--steps", "1200", *args[8:]]) == 0  # resumes at 800
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["steps"] == 1200
    assert main(["eval", "matchup", str(out / "last.pt"), "bot", "--episodes", "4", "--seeds", "1", "--games", "4",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert sum(report["fault_counts"].values()) == 4


def test_bad_opponents_and_rates_are_refused(tmp_path, capsys):
    assert main(["train", "high-level", "--opponent", str(tmp_path / "none.pt"), "--out", str(tmp_path)]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert main(["train", "high-level", "--lr", "-1", "--out", str(tmp_path)]) == 2
    assert "--lr must be a positive number, got -1.0" in capsys.readouterr().err


def test_a_population_file_is_an_opponent_as_it_plays(tmp_path, capsys):
    """`--opponent population.json` trains against its members by their weights, each with its own
    skills: the headline as it plays, not its high level over the shipped skills."""
    from workers import checkpoint

    headline = checkpoint.REPO / "checkpoints" / "league" / "hcsp" / "population.json"
    stage2 = checkpoint.REPO / "checkpoints" / "league" / "stage2" / "population.json"
    out = tmp_path / "hl"
    assert main(["train", "high-level", "--opponent", str(headline), "--opponent", str(stage2), "--steps", "400",
                 "--games", "4", "--rollout-steps", "100", "--out", str(out)]) == 0
    _, manifest = highlevel.load(out / "last.pt")
    opponents, weights = manifest["meta"]["opponents"], manifest["meta"]["weights"]
    document = json.loads(stage2.read_text())
    assert len(opponents) == 1 + len(document["members"]) and abs(sum(weights) - 1) < 1e-9
    assert weights[0] == 0.5  # each argument an equal share, a population's split by its members' weights
    assert set(opponents[0]["skills"]) == {"attack", "pass", "serve", "set"}
    assert all(checkpoint.file_sha256(p) for p in opponents[0]["skills"].values())
    assert main(["train", "high-level", "--opponent", str(tmp_path / "none.json"), "--out", str(tmp_path)]) == 2
    assert "is not a population file" in capsys.readouterr().err


def test_a_flat_population_is_an_opponent(tmp_path):
    """A flat baseline's population.json (and a flat checkpoint) trains a high level against it:
    its drones act by the flat network, the learner's through the team controller."""
    from workers import checkpoint

    sp = checkpoint.REPO / "checkpoints" / "league" / "sp_equal" / "population.json"
    out = tmp_path / "hl"
    assert main(["train", "high-level", "--opponent", str(sp), "--steps", "400", "--games", "4",
                 "--rollout-steps", "100", "--out", str(out)]) == 0
    _, manifest = highlevel.load(out / "last.pt")
    opponents = manifest["meta"]["opponents"]
    assert {o["kind"] for o in opponents} == {"flat"} and all(checkpoint.file_sha256(o["path"]) == o["sha256"]
                                                             for o in opponents)
    progress = [json.loads(x) for x in (out / "progress.jsonl").read_text().splitlines()]
    assert progress[-1]["steps"] == 400 and progress[-1]["win_rate"] is not None
