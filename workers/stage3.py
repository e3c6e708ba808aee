"""Stage III, co-self-play: refine one skill jointly with a copy of the high level, in the live game.

The candidate team plays a copy of a Stage II high level whose drones run the skill under
refinement (a `SkillTrainee`, sampling) wherever that high level chose it; every other network
stays frozen, and the opponents are the frozen Stage II population (drawn per point by its
weights) with the original pool. Both learn from the same points:

- the high level as in Stage II (one transition per event, `workers.mappo`);
- the skill from its own steps: each drone of the candidate team is a stream, and a transition is
  one control step the skill ran for it, with the reward summed (discounted) until the stream's
  next such step or the point's end: the high level's reward (c1 win or loss, c2 per legal team
  hit) minus c3 x KL(pi || pi_ref) of that step, pi_ref the skill before refinement. The update is
  PPO on those transitions (`update_from_events`), with the reference's observation statistics frozen,
  so that the KL measures the policy's change only.

`refine_skill` runs it on one machine (resumable from OUT/last.pt) with a checkpoint of both
networks every `checkpoint_every` updates, then plays each checkpoint against the Stage II
population (the head-to-head protocol) and keeps the best when its win rate passes the threshold.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from sim.errors import UserError, first_line
from sim.options import DEFAULT_POOL, STAGE3_SKILLS
from sim.spec import ROLES
from workers import checkpoint, highlevel
from workers.config import PPOConfig
from workers.mappo import EventBatch, HighLevelPPO, HighLevelPPOConfig, event_gae
from workers.policy import SkillPolicy
from workers.ppo import PPO
from workers.progress import ProgressLog
from workers.rollout import Rollouts
from workers.trainee import trainee_state

TEAM = len(ROLES)
WINDOW = 20  # updates over which the training win rate is counted


def update_from_events(ppo: PPO, events: EventBatch, stale: bool = False) -> dict[str, float]:
    """PPO of a skill from event transitions (`EventBatch` with continuous actions): GAE along each
    stream's chain (`workers.mappo.event_gae`), then `PPO.update_samples` (`stale`: collected one
    update behind). The observation statistics stay the reference's; the value normaliser learns
    the new returns."""
    n = len(events)
    if n < 2:
        return {"skill_transitions": n}
    batch = events.arrays()
    adv, returns = event_gae(batch, ppo.config.gae_lambda)
    with torch.no_grad():
        features = ppo.policy.features(torch.as_tensor(batch["obs"])).numpy()
    stats = ppo.update_samples(features, batch["actions"], batch["logp"], adv, returns, stale=stale)
    return {"skill_transitions": n, "skill_mean_return": float(returns.mean()),
            **{f"skill_{k}": v for k, v in stats.items()}}


def refinable(skills: list[str]) -> None:
    bad = [s for s in skills if s not in STAGE3_SKILLS]
    if bad or not skills:
        raise UserError(f"skills to refine: {bad or skills}; each one of {list(STAGE3_SKILLS)}")


RESUME_FILE = "the resume file (last.pt) of a Stage III refinement"
REFINE_DEFAULTS = {"actor_lr": 1e-4, "critic_lr": 5e-4, "minibatches": 4}  # the refinement's PPO settings
REFINE_PPO = ("actor_lr", "critic_lr", "epochs", "minibatches", "clip", "entropy", "gae_lambda", "gamma")


def start_trainee(skill: str, ppo: PPOConfig) -> tuple[SkillPolicy, Path, PPOConfig]:
    """The shipped skill as the network to refine (a fresh value head and value normaliser: the
    returns are now the high level's), its checkpoint (the KL reference), and its PPO settings:
    the network's shape from the shipped skill, the update's settings (`REFINE_PPO`) from `ppo`."""
    reference = checkpoint.shipped_checkpoint(skill)
    shipped, manifest, _ = checkpoint.load(reference, skill=skill)
    config = PPOConfig.model_validate({**manifest["config"].get("ppo", {}),
                                       **{k: getattr(ppo, k) for k in REFINE_PPO}})
    policy = SkillPolicy(shipped.obs_dim, 4, config)
    fresh = {k: v for k, v in policy.state_dict().items() if k.startswith(("critic.", "value_norm."))}
    policy.load_state_dict({**shipped.state_dict(), **fresh})
    return policy, reference, config


def refine_skill(skills: list[str], high_level: str | Path, opponents: list[dict], weights: list[float],
                 updates: int, checkpoint_every: int, out: Path, games: int = 64, rollout_steps: int = 200,
                 seed: int = 0, kl_coef: float = 1e-4, ppo: PPOConfig | None = None,
                 high_level_ppo: HighLevelPPOConfig | None = None, win_reward: float = 20.0,
                 hit_reward: float = 2.0, eval_episodes: int = 200, eval_seeds: int = 1, threshold: float = 0.7,
                 nthread: int = 1, rollouts: Any = None, overlap: bool = False,
                 frozen: Mapping[str, str] | None = None, flat_after: int = 0, stage1_episodes: int = 0,
                 refine_high_level: bool = True, log=print) -> dict:
    """Algorithm 1 for `skills` (one, or several at once for the ablation): `updates` joint updates
    of the skills and a copy of `high_level` against `opponents` (high-level specs with
    `weights`), a checkpoint every `checkpoint_every` updates, then each checkpoint against the
    opponents. Returns the checkpoints' win rates and the best, `kept` when it reaches `threshold`.
    `frozen` ({pool key: skill checkpoint}): networks the candidate's drones run, frozen, instead
    of the pool's (the skills earlier refinements kept); a checkpoint's candidate plays them too.
    `flat_after` (0: never): once the training win rate (over the last `WINDOW` updates, counted
    when the window is full) has not reached a new best for that many updates, the refinement
    stops early with a checkpoint: its curve has flattened. `stage1_episodes` (0: none): the best
    checkpoint's skills are measured on their Stage I tasks beside the shipped ones (`stage1_figures`).
    `refine_high_level = False`: the copy of `high_level` does not learn (no update of it); only
    the skills do, and each checkpoint's candidate runs that unchanged high level.

    With `overlap` and rollouts that collect in other processes (`workers.shards`), each update
    runs beside the next collection, which acts one update behind (the updates then weight each
    sample by current / acting probability: `stale` in `workers.ppo`)."""
    refinable(skills)
    frozen = {k: str(v) for k, v in (frozen or {}).items() if k not in skills}
    if updates < 1 or checkpoint_every < 1:
        raise UserError(f"updates {updates} and checkpoint_every {checkpoint_every}: both at least 1")
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    ppo = ppo or PPOConfig(**REFINE_DEFAULTS)
    hl_config = high_level_ppo or HighLevelPPOConfig()
    hl_policy, hl_manifest = highlevel.load(high_level)
    if tuple(hl_policy.head_sizes) != DEFAULT_POOL.head_sizes:
        raise UserError(f"{high_level}: Stage III refines skills under a high level of the shipped pool "
                        f"{list(DEFAULT_POOL.head_sizes)}, this one has heads {list(hl_policy.head_sizes)}")
    hl_policy.train()
    hl_learner = HighLevelPPO(hl_policy, hl_config, seed=seed)
    trainees = {s: start_trainee(s, ppo) for s in skills}
    learners = {s: PPO(p, config, seed=seed + 1 + k)
                for k, (s, (p, _, config)) in enumerate(trainees.items())}
    last = out / "last.pt"
    done, steps, wall_before, cpu_before, saved = 0, 0, 0.0, 0.0, []
    best_rate, best_at = -1.0, 0  # the best full-window training win rate, and its update
    stopped = False  # the curve flattened (`flat_after`)
    if last.exists():
        afresh = "move it away to start the refinement afresh"
        try:  # a corrupt file: a UserError naming it
            payload = checkpoint.load_file(last, RESUME_FILE)
        except UserError as exc:
            raise UserError(f"{exc}; {afresh}") from None
        try:
            if not isinstance(payload, dict):
                raise TypeError(f"it holds a {type(payload).__name__}, not a table")
            held = sorted(payload.get("skills") or {})
            if held != sorted(skills):
                raise ValueError(f"it refines {held}")
            hl_policy.load_state_dict(payload["high_level"])
            hl_learner.optimizer.load_state_dict(payload["high_level_optimizer"])
            for s in skills:
                trainees[s][0].load_state_dict(payload["skills"][s])
                learners[s].optimizer.load_state_dict(payload["skill_optimizers"][s])
            meta = json.loads(payload["meta_json"])
            done, steps, wall_before, saved = meta["updates"], meta["steps"], meta["wall_time_s"], meta["checkpoints"]
            cpu_before = meta.get("cpu_time_s", 0.0)
            best_rate, best_at = meta.get("best_rate", -1.0), meta.get("best_at", done)
            stopped = bool(meta.get("stopped_early"))
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as exc:
            first = first_line(exc)
            reason = (f"it has no {exc.args[0]!r}" if isinstance(exc, KeyError)
                      else f"its networks do not fit: {first}" if isinstance(exc, RuntimeError) else first)
            raise UserError(f"{last} is not {RESUME_FILE} of {skills} ({reason}); {afresh}") from None
        log(f"resuming the refinement of {skills} from {last} at update {done}")
        # an update logged but killed before its save is played again: its first line goes
        history = out / "progress.jsonl"
        if history.is_file():
            lines = history.read_text().splitlines()
            history.write_text("".join(f"{x}\n" for x in lines if json.loads(x).get("update", 0) <= done))
    rollouts = rollouts or Rollouts(games, nthread=nthread)
    start, cpu_start = time.perf_counter(), time.process_time()
    recent: deque[tuple[int, int, int]] = deque(maxlen=WINDOW)

    def meta() -> dict:
        return {"updates": done, "steps": steps, "wall_time_s": wall_before + time.perf_counter() - start,
                "cpu_time_s": cpu_before + time.process_time() - cpu_start,
                "checkpoints": saved, "skills": skills, "high_level": str(high_level), "kl_coef": kl_coef,
                "frozen": frozen, "best_rate": best_rate, "best_at": best_at, "stopped_early": stopped,
                "refine_high_level": refine_high_level}

    def save_last() -> None:
        checkpoint.atomic_torch_save({
            "high_level": hl_policy.state_dict(), "high_level_optimizer": hl_learner.optimizer.state_dict(),
            "skills": {s: t[0].state_dict() for s, t in trainees.items()},
            "skill_optimizers": {s: learners[s].optimizer.state_dict() for s in skills},
            "meta_json": json.dumps(meta())}, last)

    def save_checkpoint() -> None:
        folder = out / f"checkpoint-{done:05d}"
        folder.mkdir(exist_ok=True)
        paths = {}
        for s, (p, reference, config) in trainees.items():
            paths[s] = str(folder / f"{s}.pt")
            checkpoint.save(paths[s], p, s, {"ppo": config.model_dump(), "stage": 3, "kl_coef": kl_coef,
                                             "parent_sha256": checkpoint.file_sha256(reference)},
                            steps, wall_before + time.perf_counter() - start)
        hl_path = folder / "high_level.pt"
        highlevel.save(hl_path, hl_policy, hl_manifest.get("pool", {}), {"stage": 3, "updates": done, "steps": steps,
                                                                          "parent": str(high_level)})
        saved.append({"update": done, "steps": steps, "high_level": str(hl_path), "skills": paths,
                      **({"frozen": frozen} if frozen else {})})

    progress = ProgressLog(out, "refine", updates, done=done, unit="update", postfix=("win_rate", "mean_kl"), log=log)
    first = done
    asynchronous = overlap and getattr(rollouts, "asynchronous", False)

    def collection(k: int):
        """The collection of update k, by the policies as they are now: begun (asynchronous) or done."""
        refine = {"kl_coef": kl_coef, "trainees": {
            s: trainee_state(p, s, s, config, ref) for s, (p, ref, config) in trainees.items()}}
        state = {"head_sizes": list(hl_policy.head_sizes), "weights": hl_policy.state_dict(),
                 **({"skills": frozen} if frozen else {})}
        collect = rollouts.submit_high_level if asynchronous else rollouts.collect_high_level
        return collect(state, opponents, weights, rollout_steps, seed=seed + 7919 * k,
                       reset=k == first,  # this call's games start afresh
                       gamma=hl_config.gamma, win_reward=win_reward, hit_reward=hit_reward, refine=refine)

    pending = collection(done) if asynchronous and done < updates and not stopped else None
    try:
        while done < updates and not stopped:
            if asynchronous:  # the next collection goes on beside this update, one update behind
                got, stale = pending.result(), done > first
                pending = collection(done + 1) if done + 1 < updates else None
            else:
                got, stale = collection(done), False
            stats = {}
            if refine_high_level:
                hl_policy.train()
                stats = hl_learner.update(got["events"], stale=stale)
            for s in skills:
                trainees[s][0].train()
                skill_stats = update_from_events(learners[s], got["skill_events"][s], stale=stale)
                stats.update({f"{s}/{k}": v for k, v in skill_stats.items()})
            done += 1
            steps += got["env_steps"]
            recent.append((got["wins"], got["draws"], got["losses"]))
            w, d, lo = (sum(r[i] for r in recent) for i in range(3))
            summary = {"update": done, "steps": steps, "win_rate": (w + 0.5 * d) / max(w + d + lo, 1),
                       "mean_kl": got["mean_kl"], **stats, "wall_time_s": wall_before + time.perf_counter() - start,
                       "cpu_time_s": cpu_before + time.process_time() - cpu_start}
            progress.record(summary, steps, 1, line={"skills": skills, "update": done, "win_rate": summary["win_rate"],
                                                     "mean_kl": got["mean_kl"]})
            if len(recent) == WINDOW and summary["win_rate"] > best_rate:
                best_rate, best_at = summary["win_rate"], done
            stopped = bool(flat_after) and len(recent) == WINDOW and done - best_at >= flat_after
            if done % checkpoint_every == 0 or done == updates or stopped:
                save_checkpoint()
            save_last()
            if stopped:
                log(f"the training win rate has not passed {best_rate:.3f} (update {best_at}) for {done - best_at} "
                    f"updates: the refinement stops at update {done} of {updates}")
                break
    finally:
        if pending is not None:  # an update failed, or the curve flattened: the shards finish their collection
            with contextlib.suppress(Exception):
                pending.result()
        progress.close()
    result = evaluate_checkpoints(out, saved, opponents, weights, eval_episodes, eval_seeds, seed, threshold,
                                  rollouts, steps, wall_before + time.perf_counter() - start, log)
    stage1 = stage1_figures(out, result["best"]["skills"], stage1_episodes, log) if result["best"] else {}
    return {**result, "updates": done, "stopped_early": stopped, "curve": refinement_curve(out), "stage1": stage1}


CURVE_POINTS = 200  # at most, in a refinement's curve kept with its result


def refinement_curve(out: Path) -> list[list[float]]:
    """(environment steps, training win rate) per update from OUT/progress.jsonl, thinned to at
    most `CURVE_POINTS` points (the last one kept)."""
    history = out / "progress.jsonl"
    if not history.is_file():
        return []
    points = [[x["steps"], x["win_rate"]] for x in map(json.loads, history.read_text().splitlines())]
    stride = max(1, -(-len(points) // CURVE_POINTS))
    thinned = points[::stride]
    return thinned if not points or thinned[-1] == points[-1] else [*thinned, points[-1]]


def stage1_figures(out: Path, skills: Mapping[str, str], episodes: int, log=print) -> dict[str, dict]:
    """Each refined skill on its Stage I task beside the shipped one (success rate, `episodes`
    episodes from seed 0; the shipped figure from the skills' manifest when it was measured so,
    else measured here too). A skill that sends the ball over the net (Serve, Attack) also has
    its rate of legal hits landing in the other court (`in_court`): the measure that still means
    something when the refinement changed where it aims. A chained skill starts from banks of
    2,048 states, as the manifest's figures were measured, or of 4 per episode under 500 episodes
    (a quick look). Cached in OUT/stage1.json: a resumed job measures nothing again."""
    from sim.tasks import task_class
    from workers.skills import evaluate_skill

    if episodes < 1:
        return {}
    cache = out / "stage1.json"
    figures = json.loads(cache.read_text()) if cache.exists() else {}
    shipped = checkpoint.shipped_manifest()["skills"]
    bank = 2048 if episodes >= 500 else max(16, 4 * episodes)
    for skill, path in skills.items():
        sha = checkpoint.file_sha256(path)
        over_the_net = bool(task_class(skill).IN_COURT)
        known = figures.get(skill, {})
        if known.get("sha256") == sha and ("in_court" in known or not over_the_net):
            continue
        entry = shipped.get(skill, {})
        if (entry.get("eval_episodes"), entry.get("eval_seed")) != (episodes, 0) or (
                over_the_net and entry.get("in_court_rate") is None):
            entry = evaluate_skill(skill, checkpoint.shipped_checkpoint(skill), episodes, 0, bank_size=bank)
        after = evaluate_skill(skill, path, episodes, 0, bank_size=bank)
        figures[skill] = {"shipped": entry["success_rate"], "refined": after["success_rate"], "episodes": episodes,
                          "sha256": sha}
        if over_the_net:
            figures[skill]["in_court"] = {"shipped": entry["in_court_rate"], "refined": after["in_court_rate"]}
        log(json.dumps({"stage1": skill, **figures[skill]}))
        checkpoint.atomic_write_text(cache, json.dumps(figures, indent=1))
    return figures


def candidate_spec(saved: Mapping[str, Any]) -> dict:
    """A checkpoint's candidate as a side: the high level copy, its drones running the refined skills
    (and those it played frozen)."""
    return {"kind": "high_level", "path": saved["high_level"],
            "skills": {**saved.get("frozen", {}), **saved["skills"]}}


def evaluate_checkpoints(out: Path, saved: list[dict], opponents: list[dict], weights: list[float], episodes: int,
                         seeds: int, seed: int, threshold: float, rollouts: Any, steps: int, wall_s: float,
                         log=print) -> dict:
    """Each saved checkpoint against the opponents (draws as half a win); the best, kept if it
    passes `threshold`. Results are cached in OUT/evaluation.json, so a resumed job re-plays none."""
    cache = out / "evaluation.json"
    results = json.loads(cache.read_text()) if cache.exists() else {}
    for entry in saved:
        name = f"checkpoint-{entry['update']:05d}"
        if name in results:
            continue
        w = d = lo = 0
        for k in range(seeds):
            got = rollouts.play([candidate_spec(entry)], [1.0], opponents, weights, episodes, seed=seed + 104729 + k)
            w, d, lo = w + got["wins"], d + got["draws"], lo + got["losses"]
        results[name] = {**entry, "wins": w, "draws": d, "losses": lo, "win_rate": (w + 0.5 * d) / max(w + d + lo, 1)}
        log(json.dumps({"evaluated": name, "win_rate": round(results[name]["win_rate"], 4), "wins": w, "draws": d,
                        "losses": lo}))
        checkpoint.atomic_write_text(cache, json.dumps(results, indent=1))
    best = max(results.values(), key=lambda r: r["win_rate"]) if results else None
    return {"checkpoints": list(results.values()), "best": best, "threshold": threshold,
            "kept": best is not None and best["win_rate"] >= threshold, "env_steps": steps, "wall_time_s": wall_s}
