"""`hcsp league run` configuration: a TOML file validated by pydantic before anything starts.

An unknown key or a bad value is a `UserError` naming the key (``section.key``) and the file.
The run is the flat-policy league (the baselines, docs/numbers.md): train a population one policy at a time
by PPO against the population's meta-strategy, evaluate every new matrix cell (least-played
first, from the evaluation's own episode budget), solve the meta-game, and finish with a Nash
average of the population.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator

from league.meta.solvers import SOLVERS
from league.store.jobs import DEFAULT_STALE_S
from league.store.models import Job, Policy, Population, Run
from sim.errors import UserError
from sim.tomlfiles import Seed, StrictModel, problems, read_toml, shown
from workers.config import PPOConfig

# The Coordinator's name, its jobs' owner (`league.running.coordinator.coordinator_name`), is this prefix
# and the run's name; a member's policy name is the population's name and "-<generation>-job<id>".
COORDINATOR_PREFIX = "coordinator:"
MEMBER_SUFFIX_CHARS = len(f"-{2**63}-job{2**63}")


def _length(column) -> int:
    return column.property.columns[0].type.length


RUN_NAME_MAX = min(_length(Run.name), _length(Job.worker) - len(COORDINATOR_PREFIX))
# A run's name, everywhere one is given (a config's [run] name, an experiment's, a command's
# argument): a folder name too (runs/<name>/artifacts), so letters, digits, '.', '_' and '-', not
# starting with '.'.
RUN_NAME_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$"
RunName = Annotated[str, Field(min_length=1, max_length=RUN_NAME_MAX, pattern=RUN_NAME_PATTERN)]
RUN_NAME_RULE = f"1 to {RUN_NAME_MAX} letters, digits, '.', '_' and '-', not starting with '.'"


def run_name(text: str) -> str:
    """A run's name as a command's argument (argparse ``type=``), by the one rule ``RunName`` keeps."""
    if not (len(text) <= RUN_NAME_MAX and re.fullmatch(RUN_NAME_PATTERN, text)):
        raise argparse.ArgumentTypeError(f"must be a run name ({RUN_NAME_RULE}), got {text!r}")
    return text


POPULATION_NAME_MAX = min(_length(Population.name), _length(Policy.name) - MEMBER_SUFFIX_CHARS)


class _Strict(StrictModel):
    """No unknown key, finite floats, 64-bit integers (`sim.tomlfiles.StrictModel`)."""


class RunSection(_Strict):
    name: RunName
    artifacts: str | None = None  # checkpoints, replays, TensorBoard logs; default runs/<name>/artifacts
    seed: Seed = 0


class WorkersSection(_Strict):
    rollout_workers: int = Field(2, ge=1)
    cpus_per_worker: int = Field(1, ge=1)  # each worker's MuJoCo threads
    games_per_worker: int = Field(16, ge=1, le=65_536)  # one VolleyballGame batch per worker, in memory at once
    # A training job's learner updates while the workers collect the next batch, which then acts
    # one update behind (each sample weighted by current / acting probability: `stale` in
    # workers/ppo.py); off: the workers wait for each update.
    overlap_updates: bool = True


class PopulationSection(_Strict):
    name: str = Field("flat", min_length=1, max_length=POPULATION_NAME_MAX)
    # flat: policies over every drone (the baselines); high_level: hierarchical strategies over
    # the frozen shipped skill pool (Stage II), starting from a uniformly random high level
    kind: Literal["flat", "high_level"] = "flat"
    solver: str = "psro_nash"
    size: int = Field(3, ge=2)
    # a shipped population.json whose members start the population (a high-level run then goes
    # straight to evaluating them, and on to Stage III when its size is theirs)
    start_from: str | None = None

    @model_validator(mode="after")
    def _known_solver(self) -> PopulationSection:
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {shown(repr(self.solver))}; choose one of {', '.join(SOLVERS)}")
        if self.start_from is not None and self.kind != "high_level":
            raise ValueError("start_from names a population of high levels: it needs kind = \"high_level\"")
        return self


class TrainSection(_Strict):
    """Training a flat policy. `rollout_steps` is the league's collection length: control steps each
    worker plays per PPO update. `ppo` is the skill trainer's PPO config, whose own `rollout_steps`
    (steps per environment in `hcsp train skill`) the league does not read, so setting it is an
    error that points here."""

    iterations: int = Field(10, ge=1)  # PPO updates per trained policy
    rollout_steps: int = Field(64, ge=1)  # control steps per worker per update
    # Each new policy starts from the newest member's weights (one learner that keeps learning,
    # its snapshots joining the population: self-play and fictitious self-play) instead of from
    # random weights (a fresh best response each time: PSRO).
    warm_start: bool = False
    ppo: PPOConfig = PPOConfig()

    @model_validator(mode="after")
    def _one_rollout_length(self) -> TrainSection:
        # (a default value passes: a dumped config, which the Coordinator validates again, holds it)
        if self.ppo.rollout_steps != PPOConfig.model_fields["rollout_steps"].default:
            raise ValueError(
                f"train.ppo.rollout_steps = {self.ppo.rollout_steps} is not read by the league (it is `hcsp train "
                f"skill`'s steps per environment); set train.rollout_steps, the control steps each worker plays "
                f"per update (now {self.rollout_steps})")
        return self


class HighLevelSection(_Strict):
    """A high-level best response (Stage II, docs/numbers.md): MAPPO with sample reallocation in the
    live game against opponents drawn per point from the population's meta-strategy. It joins the
    population when its win rate against that mixture, over its last update's points, reaches
    `threshold` after at least `min_steps`, or when it reaches `max_steps`."""

    threshold: float = Field(0.9, gt=0.0, le=1.0)
    min_steps: int = Field(1_638_400, ge=1)  # environment steps (control steps x games)
    max_steps: int = Field(163_840_000, ge=1)
    rollout_steps: int = Field(200, ge=1)  # control steps per worker per update
    lr: float = Field(1e-4, gt=0.0, allow_inf_nan=False)
    epochs: int = Field(4, ge=1)
    minibatches: int = Field(4, ge=1)
    reallocation: bool = True  # off: every control step is a transition (the paper's ablation)
    # with reallocation off, the choice a transition between events carries: "held", the choice in
    # force (the high level still acts only at events), or "sampled", a fresh draw the game ignores
    # (standard minibatch sampling of a policy queried every step, as the paper's ablation describes)
    off_choices: Literal["held", "sampled"] = "held"
    win_reward: float = Field(20.0, allow_inf_nan=False)  # c1, per won (+) or lost (-) point
    hit_reward: float = Field(2.0, allow_inf_nan=False)  # c2, per legal hit of the learner's team
    gamma: float = Field(0.995, gt=0.0, le=1.0)

    @model_validator(mode="after")
    def _steps_in_order(self) -> HighLevelSection:
        if self.max_steps < self.min_steps:
            raise ValueError(f"max_steps {self.max_steps} is below min_steps {self.min_steps}")
        return self


class Stage3Section(_Strict):
    """Stage III, co-self-play (docs/design.md, Stage III), after the Stage II population is full:
    each skill of `skills` in turn (all together with `all_at_once`, the paper's ablation) is
    refined jointly with a copy of the Stage II high level of the largest Nash weight, against
    the frozen Stage II population, for `updates` updates of `rollout_steps` control steps per
    game; a checkpoint every `checkpoint_every` updates is played against Stage II
    (`eval_episodes` x `eval_seeds`); the best joins the skill pool as a new option when its win
    rate passes `threshold`. Then a high level is trained over the grown pool against Stage II
    (the [high_level] settings), from scratch or, with `high_level_init = "copy_average"`, from
    the Stage II high level with each new option's head row the mean of the old ones. Empty
    `skills`: no Stage III.

    `opponents = "league"` plays each refinement against the league, not Stage II alone: Stage II
    (by its Nash weights) and each candidate an earlier refinement kept, as K + 1 members of
    equal weight. `build_on_kept` starts each refinement from the last kept candidate (its high
    level copy, its drones running every skill kept so far, frozen) instead of the Stage II
    leader and the shipped skills.

    `adopt_when_ungrown`: when no kept refinement grew the pool (a kept Serve or Receive replaces
    the team's network and adds no option), no new high level is trained: the last kept candidate
    (its jointly refined high level copy, its drones running every skill kept) joins the Stage III
    population as its member. `adopt_when_grown`: the same when a kept refinement did grow the pool
    (the candidate plays its refined skills in place of the pool's networks, under its own high
    level copy): no high level is trained over the grown pool.

    `refine_high_level = false`: the high level copy does not learn beside the skills (it stays the
    Stage II leader's, or the kept candidate's it starts from); only the skills are refined, and a
    candidate is that unchanged high level with the refined skills."""

    skills: list[str] = []
    all_at_once: bool = False
    kl_coef: float = Field(1e-4, ge=0.0)  # c3
    updates: int = Field(4000, ge=1)  # M
    checkpoint_every: int = Field(1000, ge=1)  # N
    # stop a refinement early once its training win rate has had no new best for this many updates (0: never)
    flat_after: int = Field(0, ge=0)
    # the best refined skills on their Stage I tasks beside the shipped ones, episodes each (0: not measured)
    stage1_episodes: int = Field(500, ge=0)
    rollout_steps: int = Field(200, ge=1)  # control steps per game per update
    games: int = Field(64, ge=1)  # games of the refining worker
    # processes the refining worker collects in (`workers.shards`; the other workers wait while a
    # refinement runs, so their cores are free); `overlap`: each update beside the next collection
    # (one update stale), which `hcsp bench stage3` measured no faster than collect-then-update
    # once the shards fill the cores
    processes: int = Field(2, ge=1, le=64)
    overlap: bool = False
    actor_lr: float = Field(1e-4, gt=0.0)
    critic_lr: float = Field(5e-4, gt=0.0)
    threshold: float = Field(0.7, ge=0.0, le=1.0)  # t
    eval_episodes: int = Field(200, ge=4)
    eval_seeds: int = Field(1, ge=1)
    high_level_init: Literal["scratch", "copy_average"] = "scratch"
    opponents: Literal["stage2", "league"] = "stage2"
    build_on_kept: bool = False
    adopt_when_ungrown: bool = False
    adopt_when_grown: bool = False
    refine_high_level: bool = True
    population: str = Field("stage3", min_length=1, max_length=POPULATION_NAME_MAX)

    @model_validator(mode="after")
    def _refinable(self) -> Stage3Section:
        from sim.options import STAGE3_SKILLS

        bad = [s for s in self.skills if s not in STAGE3_SKILLS]
        if bad or len(set(self.skills)) != len(self.skills):
            raise ValueError(f"skills {self.skills}: each once, one of {list(STAGE3_SKILLS)}")
        if self.games < self.processes:
            raise ValueError(f"games {self.games} in processes {self.processes}: at least one game per process")
        return self

    def groups(self) -> list[list[str]]:
        """The refinement jobs, in order: one skill each, or all at once."""
        if not self.skills:
            return []
        return [list(self.skills)] if self.all_at_once else [[s] for s in self.skills]


class MatchmakingSection(_Strict):
    """Whom a new member trains against (`league.meta.matchmaking`): the population's meta-strategy as
    solved (PSRO), every member alike, or prioritised fictitious self-play over the members by the
    newest member's win rates against them: ``pfsp_hard`` (1 - p)^2, ``pfsp_variance`` p (1 - p)."""

    opponents: Literal["meta_strategy", "uniform", "pfsp_hard", "pfsp_variance"] = "meta_strategy"


class FinishSection(_Strict):
    """What `hcsp league run` does once the run is done (`league.studies.finish`): export the populations,
    draw their heatmaps, play Stage III against Stage II (`episodes` x `seeds`, `games` at once)
    and `replay_points` points of it as MCAP replays, and print a summary."""

    enabled: bool = False
    episodes: int = Field(200, ge=4)
    seeds: int = Field(1, ge=1)
    games: int = Field(32, ge=1)
    replay_points: int = Field(4, ge=0)


class EvaluationSection(_Strict):
    episodes: int = Field(500, ge=4)  # per seed and matrix cell (docs/numbers.md, Evaluation)
    seeds: int = Field(3, ge=1)
    budget_episodes: int = Field(100_000, ge=1)  # evaluation's own budget, apart from training
    nash_average: bool = True


class ReplaysSection(_Strict):
    """MCAP replays of matchup episodes, in ARTIFACTS/replays/ and registered in the database."""

    rate: float = Field(0.02, ge=0.0, le=1.0)  # the share of matchup episodes logged
    all_evaluation_episodes: bool = False  # log every episode of evaluation matchups


class JobsSection(_Strict):
    max_attempts: int = Field(3, ge=1)
    heartbeat_s: float = Field(5.0, gt=0)
    # A running job whose workers answered no liveness check for this long (a dead or hung worker)
    # goes back to the queue, or fails at its last attempt (`league.store.jobs.requeue_stale`).
    stale_s: float = Field(DEFAULT_STALE_S, gt=0)
    # A training job saves its learner this often (ARTIFACTS/resume/jobJ.pt); redone, it goes on from there.
    resume_every_s: float = Field(120.0, gt=0)

    @model_validator(mode="after")
    def _stale_after_two_heartbeats(self) -> JobsSection:
        if self.stale_s <= 2 * self.heartbeat_s:
            raise ValueError(f"stale_s {self.stale_s} must exceed twice heartbeat_s {self.heartbeat_s}: a live "
                             "worker's job is heartbeated a round after its worker answers")
        return self


class DatabaseSection(_Strict):
    busy_timeout_s: float = Field(30.0, gt=0)  # how long a SQLite write waits for the lock per try


class LeagueConfig(_Strict):
    run: RunSection
    workers: WorkersSection = WorkersSection()
    population: PopulationSection = PopulationSection()
    train: TrainSection = TrainSection()
    high_level: HighLevelSection = HighLevelSection()
    stage3: Stage3Section = Stage3Section()
    matchmaking: MatchmakingSection = MatchmakingSection()
    finish: FinishSection = FinishSection()
    evaluation: EvaluationSection = EvaluationSection()
    replays: ReplaysSection = ReplaysSection()
    jobs: JobsSection = JobsSection()
    database: DatabaseSection = DatabaseSection()

    @model_validator(mode="after")
    def _budget_covers_matrix(self) -> LeagueConfig:
        n = self.population.size
        needed = n * (n - 1) // 2 * self.evaluation.episodes * self.evaluation.seeds
        if self.evaluation.budget_episodes < needed:
            raise ValueError(
                f"evaluation.budget_episodes {self.evaluation.budget_episodes} is below the {needed} episodes that "
                f"the {n * (n - 1) // 2} cells of a population of {n} need "
                f"({self.evaluation.episodes} episodes x {self.evaluation.seeds} seeds each)")
        return self

    @model_validator(mode="after")
    def _stage3_needs_high_levels(self) -> LeagueConfig:
        if self.stage3.skills and self.population.kind != "high_level":
            raise ValueError("stage3.skills refines skills under high levels: it needs population.kind = "
                             "\"high_level\"")
        if self.stage3.skills and self.stage3.population == self.population.name:
            raise ValueError(f"stage3.population {self.stage3.population!r} must differ from population.name")
        return self

    def artifact_dir(self) -> Path:
        return Path(self.run.artifacts or f"runs/{self.run.name}/artifacts")


def parse_config(data: dict[str, Any], source: str) -> LeagueConfig:
    try:
        return LeagueConfig.model_validate(data)
    except ValidationError as exc:
        raise UserError(f"{source}: {problems(exc, top='config')}") from None


def load_config(path: str | Path) -> LeagueConfig:
    return parse_config(read_toml(path), str(path))
