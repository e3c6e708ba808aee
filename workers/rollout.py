"""Playing the 3v3 game with flat policies: matchups (outcome counts) and PPO trajectories.

`Rollouts` owns one `VolleyballGame` batch and is usable on its own; as a Ray actor whose MuJoCo
threads are its CPU share it is a `workers.rollout_worker.RolloutWorker`. Policies arrive as `PolicyState`s
(through the object store when remote); each side of a matchup is a list of policies with a
sampling distribution, and every episode draws one policy per side.

A matchup of N episodes is played as a schedule: episode i puts side A in seat (team) i % 2 and
lets side A serve first when (i // 2) % 2 == 0, so each side serves first in half the episodes
and sits in each seat in half (exactly when N is a multiple of 4). Everything is drawn from the
job's seed, so a redone job gives the same counts.
"""

from __future__ import annotations

import copy
import time
from collections import Counter
from typing import Any

import numpy as np
import torch

from sim.game import VolleyballGame
from sim.observations import high_level_obs
from sim.spec import HOVER_ACTION
from workers.flat import ACT_DIM, OBS_DIM, TEAM, PolicyState, drone_obs, from_state
from workers.flat import load as load_flat
from workers.hierarchy import (
    HighLevel,
    LearningHighLevel,
    frozen_overrides,
    high_level_from_spec,
    is_high_level,
    load_pool_skills,
    pool_of,
)
from workers.highlevel import HighLevelPolicy
from workers.mappo import PendingTransitions
from workers.policy import SkillPolicy
from workers.ppo import Rollout
from workers.rallies import RallyCounter, fault_key, schedule
from workers.replay import EpisodeRecorder
from workers.team_controller import TeamController
from workers.trainee import SkillTrainee

Player = SkillPolicy | HighLevel


def flat_player(side: PolicyState | dict[str, Any]) -> SkillPolicy:
    """A flat side's network: from its PolicyState, or loaded from a spec {"kind": "flat", "path",
    "sha256"} (how a trainer's opponents name a flat policy)."""
    if side.get("kind") == "flat":
        return from_state(load_flat(side["path"], side.get("sha256")))
    return from_state(side)


class Rollouts:
    def __init__(self, batch: int, nthread: int = 1, torch_threads: int = 1) -> None:
        torch.set_num_threads(torch_threads)
        self.batch, self.nthread = batch, nthread
        self.game = VolleyballGame(batch, seed=0, nthread=nthread)
        self.busy_s = 0.0  # time inside play/collect, for the waiting fraction
        self.steps = 0
        self._train: dict[str, Any] | None = None
        self._controller: TeamController | None = None  # for high-level sides, made on first use

    def load(self) -> dict[str, float | int]:
        return {"busy_s": self.busy_s, "steps": self.steps}

    def controller(self, specs: list | None = None) -> TeamController:
        """The hierarchical team controller of this worker's games, in the skill pool that the
        high-level `specs` play in (`workers.hierarchy.pool_of`; the shipped pool by default). It
        is kept while the pool stays the same."""
        pool, paths = pool_of([s for s in specs or [] if isinstance(s, dict)])
        if self._controller is None or self._controller.pool != pool:
            skills, _ = load_pool_skills(pool, paths)
            self._controller = TeamController(self.batch, skills, pool)
        return self._controller

    def _act(self, players: list[Player], keys: np.ndarray, view) -> np.ndarray:
        """Actions (B, 6, 4) where team t of game g is played by players[keys[g, t]]: a flat policy
        acts for each of its drones, a high level through the team controller."""
        actions = np.full((self.batch, 2, TEAM, ACT_DIM), HOVER_ACTION)
        high = np.array([isinstance(p, HighLevel) for p in players])
        flat_obs = None
        for k in np.unique(keys[~high[keys]]):
            rows = keys == k
            flat_obs = drone_obs(view) if flat_obs is None else flat_obs
            act = players[k].act(flat_obs[rows].reshape(-1, OBS_DIM))[0]
            actions[rows] = act.reshape(-1, TEAM, ACT_DIM)
        if high.any():
            seats = np.where(high[keys], keys, -1)
            led = self._controller.act(view, seats, [p if h else None for p, h in zip(players, high, strict=True)])
            actions[seats >= 0] = led.reshape(self.batch, 2, TEAM, ACT_DIM)[seats >= 0]
        return np.clip(actions, -1.0, 1.0).reshape(self.batch, 2 * TEAM, ACT_DIM)

    def play(self, side_a: list[PolicyState | dict], weights_a: list[float], side_b: list[PolicyState | dict],
             weights_b: list[float], episodes: int, seed: int, replay: dict[str, Any] | None = None) -> dict[str, Any]:
        """Play ``episodes`` episodes; counts from side A's point of view. A side's members are flat
        `PolicyState`s or high-level specs (`workers.hierarchy`: bot, random, a checkpoint). With
        ``replay`` ({"dir", "rate", "metadata"}, and "config": TOML text attached to each file) a share
        of the episodes is logged to MCAP files there (returned under "replays" with their metadata).
        "rally" counts the points' hits, net crossings, drone faults and second attacks (both teams
        attacked over the net)."""
        start = time.perf_counter()
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        specs = [s for s in (*side_a, *side_b) if is_high_level(s)]
        controller = self.controller(specs) if specs else None
        pool = controller.pool if controller is not None else None
        players: list[Player] = [high_level_from_spec(s, pool, seed=seed + i) if is_high_level(s) else flat_player(s)
                                 for i, s in enumerate((*side_a, *side_b))]
        hierarchical = [p for p in players if isinstance(p, HighLevel)]
        pa, pb = np.asarray(weights_a, float), np.asarray(weights_b, float)
        seats, a_serves = schedule(episodes)
        game, batch = self.game, self.batch
        game.reset(seed=seed)
        a_team = np.zeros(batch, dtype=np.int64)
        pick = np.zeros((batch, 2), dtype=np.int64)  # player index per game and team
        episode = np.full(batch, -1)  # the scheduled episode each game plays (-1: none left)
        next_episode = 0
        rally = RallyCounter(batch)

        def assign(games: np.ndarray) -> None:
            nonlocal next_episode
            games = games[: max(0, episodes - next_episode)]
            if games.size == 0:
                return
            ids = np.arange(next_episode, next_episode + games.size)
            next_episode += games.size
            episode[games], a_team[games] = ids, seats[ids]
            a_choice = rng.choice(len(side_a), size=games.size, p=pa)
            b_choice = len(side_a) + rng.choice(len(side_b), size=games.size, p=pb)
            pick[games, a_team[games]] = a_choice
            pick[games, 1 - a_team[games]] = b_choice
            game.reset_games(games, serving=np.where(a_serves[ids], a_team[games], 1 - a_team[games]))
            rally.reset(games)
            if controller is not None:
                controller.new_points(games, game.serving[games])
                for player in hierarchical:
                    player.new_points(np.concatenate([games * 2, games * 2 + 1]))
            if recorder is not None:
                recorder.begin(games, {int(g): {"episode": int(e), "side_a_team": int(a_team[g])}
                                       for g, e in zip(games, ids, strict=True)})

        recorder = None
        if replay is not None and replay["rate"] > 0:
            recorder = EpisodeRecorder(game, replay["dir"], replay["rate"], seed=seed, auto_begin=False,
                                       metadata={**replay.get("metadata", {}), "seed": seed},
                                       config_text=replay.get("config"), prefix=f"seed{seed}-episode")
        logged: list[dict[str, Any]] = []
        assign(np.arange(batch))
        view = game._observe()  # the views of the points just set (VolleyballGame has no public re-observe)
        counts: Counter[str] = Counter()
        faults: Counter[str] = Counter()
        by_schedule: Counter[str] = Counter()
        picks = np.zeros(len(players), dtype=np.int64)  # episodes each player played
        finished, steps = 0, 0
        while finished < episodes:
            actions = self._act(players, pick, view)
            if recorder is not None and controller is not None:
                for games, teams, choices in controller.last_decisions:
                    recorder.decisions(games, teams, [controller.describe(c) for c in choices])
            step = game.step(actions)
            rally.step(step, game)
            if controller is not None:
                controller.observe(step, game.serving)
            if recorder is not None:
                for path, meta in recorder.step(step, actions):
                    logged.append({"path": str(path), "meta": meta})
            steps += batch
            view = step.view
            ended = np.flatnonzero(step.done)
            replay = []
            for g, record in zip(ended, step.records, strict=True):
                if episode[g] < 0:
                    continue
                outcome = "draws" if record.winner is None else "wins" if record.winner == a_team[g] else "losses"
                counts[outcome] += 1
                faults[fault_key(record, int(a_team[g]))] += 1
                seat_serve = f"seat{a_team[g]}_{'serve' if a_serves[episode[g]] else 'receive'}"
                by_schedule[f"{seat_serve}_{outcome}"] += 1
                picks[pick[g]] += 1
                rally.count(g, record, int(a_team[g]), bool(a_serves[episode[g]]))
                finished += 1
                episode[g] = -1
                replay.append(g)
            rally.reset(ended)
            if replay:
                assign(np.asarray(replay))
                view = game._observe()
        if recorder is not None:
            recorder.close()  # nothing is open: every logged episode was a scheduled one, and all ended
        busy = time.perf_counter() - start
        self.busy_s += busy
        self.steps += steps
        return {"replays": logged, "wins": counts["wins"], "draws": counts["draws"], "losses": counts["losses"],
                "fault_counts": dict(sorted(faults.items())), "by_schedule": dict(sorted(by_schedule.items())),
                "a_picks": picks[: len(side_a)].tolist(), "b_picks": picks[len(side_a):].tolist(),
                "rally": rally.totals, "episodes": episodes, "seed": seed, "env_steps": steps, "wall_s": busy}

    def collect_high_level(self, learner: dict[str, Any], opponents: list[dict], weights: list[float], steps: int,
                           seed: int, reset: bool, reallocation: bool = True, win_reward: float = 20.0,
                           hit_reward: float = 2.0, gamma: float = 0.995, refine: dict[str, Any] | None = None,
                           off_choices: str = "held") -> dict[str, Any]:
        """``steps`` control steps of the live game with the learning high level in seat g % 2 of
        game g, against opponents (high-level specs, or {"kind": "flat", "path", "sha256"} for a flat
        policy) drawn per point with ``weights``. Reward:
        ``win_reward`` x (+1 for a won point, -1 for a lost one) + ``hit_reward`` per legal hit of
        the learner's team. Returns the event transitions (`workers.mappo.EventBatch`, one per
        decision; with ``reallocation`` off one per control step, carrying the choice in force, or
        with ``off_choices = "sampled"`` between the learner's decisions a fresh draw that the game
        ignores) and
        the points' outcomes. ``learner`` is {"head_sizes", "weights"} of a `HighLevelPolicy`, and
        "refined" when it plays a grown skill pool (`workers.hierarchy.pool_of`), "skills" when its
        drones run networks of their own ({pool key: skill checkpoint}). The games go on
        from call to call unless ``reset``, and so do their opponents: built once per reset (or
        when ``opponents`` change), they keep what they hold per seat (the Bot's attack side
        alternates across calls as it does in a matchup).

        With ``refine`` ({"kl_coef", "trainees": {pool key: `workers.trainee.trainee_state`}}) the
        learner's drones run those skills under training (Stage III): "skill_events" then holds
        each one's transitions (`workers.trainee.SkillTrainee`) and "mean_kl" their mean KL to
        their references."""
        start = time.perf_counter()
        game, batch = self.game, self.batch
        policy = HighLevelPolicy(tuple(learner["head_sizes"]))
        policy.load_state_dict(learner["weights"])
        policy.eval()
        controller = self.controller([{"kind": "high_level", "refined": learner.get("refined", [])}, *opponents])
        rows = np.arange(batch)
        seat = rows % 2  # the learner's team in each game
        if reset or self._train is None or "pending" not in self._train:
            rng = np.random.default_rng(seed)
            torch.manual_seed(seed)
            view = game.reset(seed=seed)
            controller.new_points(rows, game.serving.copy())
            self._train = {"rng": rng, "view": view, "opponent": rng.choice(len(opponents), size=batch, p=weights),
                           "pending": PendingTransitions(batch, gamma), "specs": None}
        state = self._train
        rng, view, opponent, pending = state["rng"], state["view"], state["opponent"], state["pending"]
        pending.gamma = gamma
        if state["specs"] != opponents:  # the opponents live as long as their games: the Bot keeps per-seat state
            state["others"] = [high_level_from_spec(spec, controller.pool, seed=seed + 1 + k) if is_high_level(spec)
                               else flat_player(spec) for k, spec in enumerate(opponents)]
            state["specs"] = copy.deepcopy(opponents)
        others = state["others"]
        any_flat = not all(isinstance(p, HighLevel) for p in others)
        learner_hl = LearningHighLevel(policy, pending, seed=seed, record=reallocation)
        trainees = {key: SkillTrainee(t, batch, gamma, refine["kl_coef"], seed=seed + 31 + k)
                    for k, (key, t) in enumerate((refine or {}).get("trainees", {}).items())}
        # networks of its own (skills kept by earlier refinements), frozen, beside those under training
        learner_hl.skills = {**frozen_overrides(learner.get("skills", {}), controller.pool), **trainees}
        players: list[HighLevel | None] = [learner_hl, *others]
        ignored = torch.Generator().manual_seed(seed + 7)  # draws the game ignores (off_choices "sampled")
        outcomes: Counter[str] = Counter()
        for _ in range(steps):
            seats = np.zeros((batch, 2), dtype=np.int64)
            seats[rows, 1 - seat] = 1 + opponent
            # a flat opponent acts for its drones, the high levels through the team controller
            actions = self._act(players, seats, view) if any_flat else controller.act(view, seats, players)
            if not reallocation:  # every control step is a transition: the seat's choice, or a fresh draw
                obs = high_level_obs(view)[rows, seat]
                choice = controller.choice[rows, seat].copy()
                if off_choices == "sampled":  # between the learner's decisions, a draw the game ignores
                    decided = np.zeros(batch, dtype=bool)
                    for g, t, _ in controller.last_decisions:
                        decided[g[t == seat[g]]] = True
                    if not decided.all():
                        choice[~decided] = policy.act(obs[~decided], ignored)[0]
                pending.decide(rows, obs, choice, *policy.score(obs, choice))
            step = game.step(actions)
            reward = hit_reward * step.judged.legal_hits.reshape(batch, 2, TEAM)[rows, seat].sum(axis=1)
            won = step.done & (step.judged.winner == seat)
            lost = step.done & (step.judged.winner == 1 - seat)
            reward = reward + win_reward * (won.astype(float) - lost.astype(float))
            pending.add_reward(rows, reward)
            for trainee in trainees.values():
                trainee.add_reward(reward)
            controller.observe(step, game.serving)
            ended = np.flatnonzero(step.done)
            if ended.size:
                pending.end_points(ended)
                for trainee in trainees.values():
                    trainee.end_points(ended)
                outcomes.update({"wins": int(won.sum()), "losses": int(lost.sum()),
                                 "draws": int(ended.size - won.sum() - lost.sum())})
                opponent[ended] = rng.choice(len(opponents), size=ended.size, p=weights)
                for player in players:
                    if isinstance(player, HighLevel):
                        player.new_points(np.concatenate([ended * 2, ended * 2 + 1]))
            view = step.view
        state["view"] = view
        events = pending.cut(policy.values(high_level_obs(view)[rows, seat]))
        busy = time.perf_counter() - start
        self.busy_s += busy
        self.steps += steps * batch
        out = {"events": events, "wins": outcomes["wins"], "draws": outcomes["draws"], "losses": outcomes["losses"],
               "env_steps": steps * batch, "wall_s": busy}
        if refine is not None:
            kls = [t.mean_kl() for t in trainees.values() if t.mean_kl() is not None]
            out["skill_events"] = {key: t.cut() for key, t in trainees.items()}
            out["mean_kl"] = float(np.mean(kls)) if kls else None
        return out

    def collect(self, learner: PolicyState, opponents: list[PolicyState], weights: list[float], steps: int,
                seed: int, reset: bool) -> Rollout:
        """``steps`` control steps of PPO data for the learner's three drones in every game (the
        learner sits in seat g % 2 of game g); the opponent is drawn per episode from
        ``opponents`` with ``weights``, or is the learner itself when there are none. Rewards:
        +1 to each learner drone when its team wins the point, -1 when it loses."""
        start = time.perf_counter()
        game, batch = self.game, self.batch
        policy = from_state(learner)
        others = [from_state(s) for s in opponents] or [policy]
        probs = np.asarray(weights, float) if opponents else np.ones(1)
        if reset or self._train is None:
            rng = np.random.default_rng(seed)
            torch.manual_seed(seed)
            view = game.reset(seed=seed)
            self._train = {"rng": rng, "view": view, "opponent": rng.choice(len(others), size=batch, p=probs)}
        rng, view, opponent = self._train["rng"], self._train["view"], self._train["opponent"]
        seat = np.arange(batch) % 2
        envs = batch * TEAM
        raw = np.zeros((steps, envs, OBS_DIM), np.float32)
        feats = np.zeros((steps, envs, OBS_DIM), np.float32)
        actions = np.zeros((steps, envs, ACT_DIM))
        logp, values, rewards, dones = (np.zeros((steps, envs)) for _ in range(4))
        rows = np.arange(batch)
        for t in range(steps):
            obs = drone_obs(view)  # (B, 2, 3, 103)
            own = obs[rows, seat].reshape(envs, OBS_DIM)
            x, act, lp, value = policy.sample(own)
            full = np.full((batch, 2, TEAM, ACT_DIM), HOVER_ACTION)
            full[rows, seat] = act.reshape(batch, TEAM, ACT_DIM)
            for k in np.unique(opponent):
                games = np.flatnonzero(opponent == k)
                full[games, 1 - seat[games]] = others[k].act(
                    obs[games, 1 - seat[games]].reshape(-1, OBS_DIM))[0].reshape(-1, TEAM, ACT_DIM)
            step = game.step(np.clip(full, -1.0, 1.0).reshape(batch, 2 * TEAM, ACT_DIM))
            reward = np.zeros(batch)
            ended = np.flatnonzero(step.done)
            for g, record in zip(ended, step.records, strict=True):
                if record.winner is not None:
                    reward[g] = 1.0 if record.winner == seat[g] else -1.0
            if ended.size:
                opponent[ended] = rng.choice(len(others), size=ended.size, p=probs)
            raw[t], feats[t], actions[t], logp[t], values[t] = own, x, act, lp, value
            rewards[t] = np.repeat(reward, TEAM)
            dones[t] = np.repeat(step.done.astype(float), TEAM)
            view = step.view
        last = drone_obs(view)[rows, seat].reshape(envs, OBS_DIM)
        self._train["view"] = view
        busy = time.perf_counter() - start
        self.busy_s += busy
        self.steps += steps * batch
        return Rollout(obs=feats, actions=actions, logp=logp, values=values, rewards=rewards, dones=dones,
                       last_value=policy.values(last), raw_obs=raw, env_steps=steps * batch,
                       episodes=int(dones.sum() // TEAM), wall_s=busy)
