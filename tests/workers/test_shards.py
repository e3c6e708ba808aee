"""The live game split across child processes (`workers.shards`): each shard plays what the same
games in this process play, the merge joins them, errors name their shard, and a Stage III
refinement runs on them with each update beside the next collection."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest
import torch

from sim.errors import UserError
from workers import checkpoint
from workers.highlevel import HighLevelPolicy
from workers.mappo import HighLevelPPO
from workers.rollout import Rollouts
from workers.shards import SHARD_SEED, ShardedRollouts, merge_high_level, split
from workers.stage3 import REFINE_DEFAULTS, refine_skill, start_trainee
from workers.trainee import trainee_state


def stage2_leader() -> str:
    return str(checkpoint.shipped_stage2_leader())


@pytest.fixture(scope="module")
def shards():
    with ShardedRollouts(5, processes=2) as rollouts:
        yield rollouts


def test_games_split_as_evenly_as_they_go_and_too_few_are_refused():
    assert split(5, 2) == [3, 2] and split(64, 2) == [32, 32] and split(3, 3) == [1, 1, 1]
    with pytest.raises(UserError, match="2 games in 3 processes"):
        split(2, 3)


def test_a_caller_updating_beside_the_first_shard_cuts_its_games_so_each_core_carries_the_same():
    # 2 cores, the update 10% of the collection: core 0 carries 115 games and the update, core 1 141
    assert split(256, 2, caller_share=0.1) == [115, 141] and split(64, 2, caller_share=0.1) == [29, 35]
    assert split(90, 3, caller_share=0.2) == [18, 36, 36] and split(4, 2, caller_share=0.99) == [1, 3]
    assert split(6, 1, caller_share=0.5) == [6]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="pinning two shards needs two cores")
def test_balanced_shards_run_pinned_one_per_core_and_give_the_callers_cores_back():
    before = os.sched_getaffinity(0)
    with ShardedRollouts(6, processes=2, caller_share=0.2) as rollouts:
        first, second = sorted(before)[:2]
        assert os.sched_getaffinity(0) == {first} and rollouts.sizes == [2, 4]
        cores = [os.sched_getaffinity(p.pid) for p in rollouts._procs]
        assert cores == [{first}, {second}]
        got = rollouts.play([{"kind": "bot"}], [1.0], [{"kind": "random"}], [1.0], 2, 0)
        assert got["wins"] + got["draws"] + got["losses"] == 2
    assert os.sched_getaffinity(0) == before


def test_each_shard_plays_its_games_as_this_process_would_and_the_merge_joins_them(shards):
    from workers.config import PPOConfig

    torch.set_num_threads(1)
    policy = HighLevelPolicy()
    state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
    trainee, reference, config = start_trainee("set", PPOConfig(**REFINE_DEFAULTS))
    refine = {"kl_coef": 1e-4, "trainees": {"set": trainee_state(trainee, "set", "set", config, reference)}}
    args = (state, [{"kind": "bot"}], [1.0], 60)
    pending = shards.submit_high_level(*args, seed=11, reset=True, refine=refine)
    with pytest.raises(RuntimeError, match="still under way"):  # one collection at a time
        shards.submit_high_level(*args, seed=12, reset=False)
    got = pending.result()
    alone = [Rollouts(n).collect_high_level(*args, seed=11 + SHARD_SEED * k, reset=True, refine=refine)
             for k, n in enumerate(shards.sizes)]
    want = merge_high_level(alone)
    assert got["cpu_s"] > 0 and got["env_steps"] == 60 * 5 == want["env_steps"]
    assert [got[k] for k in ("wins", "draws", "losses")] == [want[k] for k in ("wins", "draws", "losses")]
    for mine, theirs in ((got["events"], want["events"]), (got["skill_events"]["set"], want["skill_events"]["set"])):
        a, b = mine.arrays(), theirs.arrays()
        assert len(mine) == len(theirs) > 0 and all(np.array_equal(a[k], b[k]) for k in a)
    # the second shard's chains point into its own part of the joined batch
    first = len(alone[0]["events"])
    tail = got["events"].arrays()["next_index"][first:]
    assert ((tail == -1) | (tail >= first)).all()
    kls = [o["mean_kl"] for o in alone if o["mean_kl"] is not None]
    assert got["mean_kl"] == (pytest.approx(np.mean(kls)) if kls else None)


def test_a_shards_error_names_the_shard_and_the_shards_go_on(shards):
    bad = {"head_sizes": [2, 2], "weights": HighLevelPolicy().state_dict()}
    with pytest.raises(RuntimeError, match="shard 0: .*shard 1: "):
        shards.collect_high_level(bad, [{"kind": "random"}], [1.0], 5, seed=0, reset=True)
    got = shards.play([{"kind": "random"}], [1.0], [{"kind": "bot"}], [1.0], 2, seed=0)
    assert got["wins"] + got["draws"] + got["losses"] == 2


def test_a_stale_high_level_update_clips_around_the_current_policy():
    """The high level's `stale` update, as the skills' (`workers.ppo`): with the acting policy
    exp(-d) times less likely to have chosen so than the current one, the actor's gradient (the
    trunk and heads feel only the surrogate when the entropy bonus is off) is exp(d) times that
    of a plain update whose old policy is the current one."""
    from workers.mappo import HighLevelPPOConfig

    torch.manual_seed(0)
    policy = HighLevelPolicy()
    state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
    events = Rollouts(8).collect_high_level(state, [{"kind": "random"}], [1.0], 150, seed=5, reset=True)["events"]
    batch = events.arrays()
    probe = copy.deepcopy(policy)  # the current policy as the update sees it: its observation statistics updated
    probe.obs_norm.update(torch.as_tensor(batch["obs"]))
    with torch.no_grad():
        proximal = probe.evaluate(torch.as_tensor(batch["obs"]), torch.as_tensor(batch["actions"].astype(np.int64)))[0]
    d = 0.25
    behaviour, aligned = copy.deepcopy(events), copy.deepcopy(events)
    behaviour.logp, aligned.logp = [float(x) - d for x in proximal], [float(x) for x in proximal]
    config = HighLevelPPOConfig(epochs=1, minibatches=1, entropy=0.0, max_grad_norm=1e9)
    twin = copy.deepcopy(policy)
    plain = HighLevelPPO(twin, config, seed=1).update(aligned)
    stale = HighLevelPPO(policy, config, seed=1).update(behaviour, stale=True)
    assert len(events) > 10 and stale["clip_frac"] == plain["clip_frac"] == 0.0  # ratio 1 around the current policy
    actor = [*policy.trunk.parameters(), *policy.heads.parameters()]
    theirs = [*twin.trunk.parameters(), *twin.heads.parameters()]
    assert max(float(p.grad.abs().max()) for p in theirs) > 1e-5  # a gradient to compare
    for mine, other in zip(actor, theirs, strict=True):
        assert torch.allclose(mine.grad, np.exp(d) * other.grad, rtol=1e-3, atol=1e-8)


def test_a_refinement_on_shards_updates_beside_its_collections_and_resumes(tmp_path, shards):
    opponents, weights = [{"kind": "random"}, {"kind": "bot"}], [0.5, 0.5]
    kwargs = dict(skills=["set"], high_level=stage2_leader(), opponents=opponents, weights=weights,
                  checkpoint_every=1, out=tmp_path / "refine", rollout_steps=120, eval_episodes=4,
                  threshold=0.0, rollouts=shards, overlap=True, log=lambda _: None)
    first = refine_skill(updates=2, **kwargs)
    resumed = refine_skill(updates=3, **kwargs)  # the same folder: resumes at update 2
    lines = [json.loads(line) for line in (tmp_path / "refine" / "progress.jsonl").read_text().splitlines()]
    assert [line["update"] for line in lines] == [1, 2, 3]
    assert resumed["env_steps"] == 3 * 120 * 5 and [c["update"] for c in resumed["checkpoints"]] == [1, 2, 3]
    assert resumed["checkpoints"][:2] == first["checkpoints"]
    assert all(line["set/skill_transitions"] > 1 for line in lines)
