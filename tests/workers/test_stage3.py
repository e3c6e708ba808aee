"""Stage III's pieces without Ray: the KL penalty, the grown skill pool and its heads, the skill
under refinement in the live game, and a refinement killed and resumed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sim.errors import UserError
from sim.options import DEFAULT_POOL, grown_pool
from workers import checkpoint, highlevel
from workers.hierarchy import high_level_from_spec, load_pool_skills, pool_of
from workers.highlevel import HighLevelPolicy
from workers.rollout import Rollouts
from workers.stage3 import refine_skill, start_trainee
from workers.team_controller import TeamController
from workers.trainee import SkillTrainee, gaussian_kl, trainee_state


def test_the_kl_penalty_matches_hand_computed_gaussians():
    # dim 1: log(2/1) + (1 + (0-1)^2) / (2*4) - 1/2 = ln 2 - 1/4; dim 2: log(2/2) + (4 + 0) / 8 - 1/2 = 0
    kl = gaussian_kl(np.array([0.0, 1.0]), np.array([1.0, 2.0]), np.array([1.0, 1.0]), np.array([2.0, 2.0]))
    assert kl == pytest.approx(np.log(2.0) - 0.25)
    assert gaussian_kl(np.zeros(4), np.full(4, 0.3), np.zeros(4), np.full(4, 0.3)) == pytest.approx(0.0)
    rng = np.random.default_rng(0)
    mean, ref_mean = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    std, ref_std = rng.uniform(0.1, 1.0, (5, 4)), rng.uniform(0.1, 1.0, (5, 4))
    p = torch.distributions.Normal(torch.as_tensor(mean), torch.as_tensor(std))
    q = torch.distributions.Normal(torch.as_tensor(ref_mean), torch.as_tensor(ref_std))
    expected = torch.distributions.kl_divergence(p, q).sum(-1).numpy()
    np.testing.assert_allclose(gaussian_kl(mean, std, ref_mean, ref_std), expected, rtol=1e-10)
    assert (gaussian_kl(mean, std, ref_mean, ref_std) > 0).all()


def test_a_head_grows_with_the_pool_and_old_options_keep_their_indices():
    pool = DEFAULT_POOL.grow("set", "set@aaaa")
    assert pool.head_sizes == (6, 4, 4) and pool.heads[1][:3] == DEFAULT_POOL.heads[1]
    new = pool.heads[1][3]
    assert (new.skill, new.key, new.name) == ("set", "set@aaaa", "set@set@aaaa")
    assert pool.base_skill("set@aaaa") == "set" and pool.skills()[-1] == "set@aaaa"
    both = pool.grow("attack", "attack@bbbb")  # attack has a left and a right option: two new ones
    assert both.head_sizes == (6, 4, 6)
    assert [(o.side, o.key) for o in both.heads[2][4:]] == [(0, "attack@bbbb"), (1, "attack@bbbb")]
    assert grown_pool([("set", "set@aaaa"), ("attack", "attack@bbbb")]) == both
    assert both.refined() == (("set", "set@aaaa"), ("attack", "attack@bbbb"))
    assert both.fits((6, 3, 4)) and both.fits((6, 4, 6)) and not DEFAULT_POOL.fits((6, 4, 4))
    with pytest.raises(UserError, match="cannot be refined"):
        DEFAULT_POOL.grow("serve", "serve@cccc")
    with pytest.raises(UserError, match="already runs"):
        pool.grow("set", "set@aaaa")


def test_a_grown_high_level_copies_and_averages_its_heads():
    torch.manual_seed(0)
    old = HighLevelPolicy((6, 3, 4))
    new = old.grown((6, 4, 4))
    obs = torch.randn(7, old.obs_dim)
    before, after = old.logits(obs), new.logits(obs)
    for k, (a, b) in enumerate(zip(before, after, strict=True)):
        torch.testing.assert_close(b[:, : a.shape[1]], a)
        if b.shape[1] > a.shape[1]:
            assert k == 1
            torch.testing.assert_close(new.heads[1].weight[3], old.heads[1].weight.mean(0))
            torch.testing.assert_close(b[:, 3], a.mean(1))  # the mean row's logit is the mean logit
    with pytest.raises(UserError, match="do not extend"):
        old.grown((6, 2, 4))


@pytest.fixture(scope="module")
def refined_set(tmp_path_factory):
    """A 'refined' Set network: the shipped one with its actor's last bias shifted, saved as a checkpoint."""
    policy, manifest, _ = checkpoint.load(checkpoint.shipped_checkpoint("set"), skill="set")
    with torch.no_grad():
        policy.actor[-1].bias.add_(0.05)
    path = tmp_path_factory.mktemp("refined") / "set.pt"
    checkpoint.save(path, policy, "set", manifest["config"], 0, 0.0)
    return str(path)


def test_an_old_high_level_plays_in_a_grown_pool_and_a_grown_one_only_there(tmp_path, refined_set):
    old_path, grown_path = tmp_path / "old.pt", tmp_path / "grown.pt"
    highlevel.save(old_path, HighLevelPolicy((6, 3, 4)), {})
    highlevel.save(grown_path, HighLevelPolicy((6, 4, 4)), {})
    refined = [{"skill": "set", "key": "set@1234abcd", "path": refined_set}]
    pool, paths = pool_of([{"kind": "high_level", "path": str(old_path)},
                           {"kind": "high_level", "path": str(grown_path), "refined": refined}])
    assert pool.head_sizes == (6, 4, 4) and paths == {"set@1234abcd": refined_set}
    assert high_level_from_spec({"kind": "high_level", "path": str(old_path)}, pool).policy.head_sizes == (6, 3, 4)
    assert high_level_from_spec({"kind": "high_level", "path": str(old_path)}).policy.head_sizes == (6, 3, 4)
    with pytest.raises(UserError, match="does not hold"):
        high_level_from_spec({"kind": "high_level", "path": str(grown_path)})  # the shipped pool: SecPass has 3
    skills, identities = load_pool_skills(pool, paths)
    assert identities[-1]["key"] == "set@1234abcd" and identities[-1]["sha256"] == checkpoint.file_sha256(refined_set)
    # the refined option runs its own network: it acts differently from the shipped Set on the same input
    controller = TeamController(2, skills, pool)
    obs = np.random.default_rng(0).normal(size=(3, skills["set"].policy.obs_dim))
    assert not np.allclose(skills["set"](obs), skills["set@1234abcd"](obs))
    assert controller.names[controller.option_skill[1, 3]] == "set@1234abcd"
    assert controller.base[controller.option_skill[1, 3]] == "set"


def test_a_skill_under_refinement_records_its_own_steps_with_the_kl_penalty():
    policy, reference, config = start_trainee("set", start_trainee_defaults())
    with torch.no_grad():
        policy.actor[-1].bias.add_(0.2)  # away from the reference: a positive KL at every step
    state = trainee_state(policy, "set", "set", config, reference)
    penalised = SkillTrainee(state, batch=4, gamma=0.99, kl_coef=0.5, seed=0)
    free = SkillTrainee(state, batch=4, gamma=0.99, kl_coef=0.0, seed=0)
    obs = np.random.default_rng(1).normal(size=(2, policy.obs_dim))
    games, teams, roles = np.array([0, 3]), np.array([0, 1]), np.array([1, 1])
    for trainee in (penalised, free):
        a1 = trainee(obs, games, teams, roles)
        trainee.add_reward(np.array([2.0, 0.0, 0.0, 0.0]))  # game 0's team hit the ball
        trainee.end_points(np.array([0, 3]))
        assert a1.shape == (2, 4)
    p, f = penalised.cut(), free.cut()
    assert len(p) == len(f) == 2  # one transition per drone stream that ran the skill
    assert f.rewards == pytest.approx([2.0, 0.0]) and f.discounts == [0.0, 0.0]  # the points ended: no bootstrap
    # each stream's reward is its team's less c3 x the KL of its step
    assert penalised.kl_sum > 0 and all(np.subtract(f.rewards, p.rewards) > 0)
    assert np.subtract(f.rewards, p.rewards).sum() == pytest.approx(0.5 * penalised.kl_sum)


def start_trainee_defaults():
    from workers.config import PPOConfig
    from workers.stage3 import REFINE_DEFAULTS

    return PPOConfig(**REFINE_DEFAULTS)


def test_a_refinement_killed_after_its_first_update_resumes_and_evaluates_its_checkpoints(tmp_path):
    # the shipped Stage II leader: it plays pass, set, attack, so Set runs within a few seconds
    stage2 = checkpoint.shipped_stage2_leader()
    opponents, weights = [{"kind": "random"}, {"kind": "bot"}], [0.5, 0.5]
    rollouts = Rollouts(4)
    kwargs = dict(skills=["set"], high_level=str(stage2), opponents=opponents, weights=weights,
                  checkpoint_every=1, out=tmp_path / "refine", rollout_steps=150, eval_episodes=4,
                  threshold=0.0, rollouts=rollouts, log=lambda _: None)
    first = refine_skill(updates=1, **kwargs)
    assert [c["update"] for c in first["checkpoints"]] == [1]
    resumed = refine_skill(updates=2, **kwargs)  # the same folder: resumes at update 1
    lines = [json.loads(line) for line in (tmp_path / "refine" / "progress.jsonl").read_text().splitlines()]
    assert [line["update"] for line in lines] == [1, 2]
    assert [c["update"] for c in resumed["checkpoints"]] == [1, 2] and resumed["env_steps"] == 2 * 150 * 4
    assert resumed["checkpoints"][0] == first["checkpoints"][0]  # evaluated once, not re-played
    assert resumed["kept"] and resumed["best"]["win_rate"] == max(c["win_rate"] for c in resumed["checkpoints"])
    refined, manifest, _ = checkpoint.load(resumed["best"]["skills"]["set"], skill="set")
    assert manifest["config"]["stage"] == 3
    assert manifest["config"]["parent_sha256"] == checkpoint.file_sha256(checkpoint.shipped_checkpoint("set"))
    shipped, _, _ = checkpoint.load(checkpoint.shipped_checkpoint("set"), skill="set")
    moved = any(not torch.equal(a, b) for a, b in zip(refined.actor.parameters(), shipped.actor.parameters(),
                                                      strict=True))
    assert moved  # the skill was trained
    assert all(line["set/skill_transitions"] > 1 for line in lines)


def test_the_shipped_stage3_candidate_plays_its_refined_set():
    from workers.population_file import load_population_side

    label, [side], weights = load_population_side(checkpoint.REPO / "checkpoints" / "league" / "stage3"
                                                  / "population.json")
    assert weights == [1.0] and set(side["skills"]) == {"set"}
    player = high_level_from_spec(side)
    assert player.policy.head_sizes == DEFAULT_POOL.head_sizes and set(player.skills) == {"set"}
    refined, manifest, _ = checkpoint.load(side["skills"]["set"], skill="set")
    assert manifest["config"]["parent_sha256"] == checkpoint.file_sha256(checkpoint.shipped_checkpoint("set"))
    shipped, _, _ = checkpoint.load(checkpoint.shipped_checkpoint("set"), skill="set")
    obs = np.random.default_rng(0).normal(size=(5, shipped.obs_dim))
    moved = player.skills["set"](obs, None, None, None)
    assert moved.shape == (5, 4) and not np.allclose(moved, shipped.frozen()(obs))


def test_the_learners_drones_run_the_frozen_skills_an_earlier_refinement_kept():
    from workers.population_file import load_population_side

    policy, _ = highlevel.load(checkpoint.shipped_stage2_leader())
    learner = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
    _, [side], _ = load_population_side(checkpoint.REPO / "checkpoints" / "league" / "stage3" / "population.json")

    def play(frozen):
        got = Rollouts(4).collect_high_level({**learner, "skills": frozen}, [{"kind": "bot"}], [1.0], 300, seed=3,
                                             reset=True, refine={"kl_coef": 1e-4, "trainees": {}})
        return got["events"].arrays()["obs"]

    alone = play({})
    # the same network as the pool's: the same games (to float rounding, its batch being smaller)
    assert np.allclose(play({"set": str(checkpoint.shipped_checkpoint("set"))}), alone, atol=1e-4)
    refined = play({"set": side["skills"]["set"]})
    assert refined.shape != alone.shape or np.abs(refined - alone).max() > 0.1  # the refined Set played


def test_a_refinement_whose_curve_flattened_stops_early_and_stays_stopped(tmp_path, monkeypatch):
    from workers import stage3

    monkeypatch.setattr(stage3, "WINDOW", 2)  # the training win rate over the last 2 updates
    kwargs = dict(skills=["set"], high_level=str(checkpoint.shipped_stage2_leader()), opponents=[{"kind": "bot"}],
                  weights=[1.0], updates=12, checkpoint_every=100, out=tmp_path / "refine", rollout_steps=60,
                  eval_episodes=4, threshold=0.0, rollouts=Rollouts(4), flat_after=1, log=lambda _: None)
    first = refine_skill(**kwargs)
    lines = [json.loads(x) for x in (tmp_path / "refine" / "progress.jsonl").read_text().splitlines()]
    rates = [x["win_rate"] for x in lines]
    assert first["stopped_early"] and first["updates"] == len(lines) < 12
    # it stopped at the first full window that was no new best, with a checkpoint there
    assert rates[-1] <= max(rates[1:-1], default=-1.0)
    assert [c["update"] for c in first["checkpoints"]] == [first["updates"]]
    again = refine_skill(**kwargs)  # resumed: it stays stopped and plays nothing new
    assert again["stopped_early"] and again["updates"] == first["updates"]
    assert (tmp_path / "refine" / "progress.jsonl").read_text().count("\n") == len(lines)


def test_a_refinement_with_its_high_level_frozen_trains_the_skill_alone(tmp_path):
    parent, _ = highlevel.load(checkpoint.shipped_stage2_leader())
    got = refine_skill(skills=["set"], high_level=str(checkpoint.shipped_stage2_leader()),
                       opponents=[{"kind": "bot"}], weights=[1.0], updates=2, checkpoint_every=2,
                       out=tmp_path / "refine", rollout_steps=150, eval_episodes=4, threshold=0.0,
                       rollouts=Rollouts(4), refine_high_level=False, log=lambda _: None)
    [saved] = got["checkpoints"]
    copy, _ = highlevel.load(saved["high_level"])
    assert all(torch.equal(a, b) for a, b in zip(copy.state_dict().values(), parent.state_dict().values(),
                                                 strict=True))  # the high level did not learn
    refined, _, _ = checkpoint.load(saved["skills"]["set"], skill="set")
    shipped, _, _ = checkpoint.load(checkpoint.shipped_checkpoint("set"), skill="set")
    assert any(not torch.equal(a, b) for a, b in zip(refined.actor.parameters(), shipped.actor.parameters(),
                                                     strict=True))  # the skill did
    lines = [json.loads(x) for x in (tmp_path / "refine" / "progress.jsonl").read_text().splitlines()]
    assert all(line["set/skill_transitions"] > 1 for line in lines)


def test_sides_whose_pools_grew_apart_play_in_one_pool_each_choosing_its_own_options(tmp_path, refined_set):
    """Two Stage III policies of independent runs: each grew the shipped pool by its own Set. The
    pool played holds both networks, and the second side's picks map to its own option."""
    mine, theirs = tmp_path / "mine.pt", tmp_path / "theirs.pt"
    highlevel.save(mine, HighLevelPolicy((6, 4, 4)), {})
    highlevel.save(theirs, HighLevelPolicy((6, 4, 4)), {})
    a = {"kind": "high_level", "path": str(mine),
         "refined": [{"skill": "set", "key": "set@aaaaaaaa", "path": refined_set}]}
    b = {"kind": "high_level", "path": str(theirs),
         "refined": [{"skill": "set", "key": "set@bbbbbbbb", "path": refined_set}]}
    pool, paths = pool_of([a, b])
    assert pool.head_sizes == (6, 5, 4) and list(paths) == ["set@aaaaaaaa", "set@bbbbbbbb"]
    first, second = high_level_from_spec(a, pool), high_level_from_spec(b, pool)
    assert first.remap is None  # its pool is a prefix of the one played
    picks = np.array([[0, 3, 1], [5, 2, 3]])
    second.choose = lambda obs, seats: picks
    mapped = second.options(np.zeros((2, 100)), np.arange(2))
    assert mapped.tolist() == [[0, 4, 1], [5, 2, 3]]  # its refined Set is the played pool's last SecPass option
    assert pool.heads[1][4].policy == "set@bbbbbbbb" and pool.heads[1][3].policy == "set@aaaaaaaa"
    big = tmp_path / "big.pt"
    highlevel.save(big, HighLevelPolicy((6, 5, 4)), {})
    with pytest.raises(UserError, match="does not hold"):  # its own pool, not the one played, bounds its heads
        high_level_from_spec({**b, "path": str(big)}, pool)
    # and they play each other in the live game, both networks loaded
    out = Rollouts(2).play([a], [1.0], [b], [1.0], 2, 0)
    assert out["wins"] + out["draws"] + out["losses"] == 2
