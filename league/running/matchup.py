"""Head-to-head evaluation of two sides (docs/numbers.md, Evaluation): `hcsp eval matchup A B`.

A side is a policy id in the database, a population name (played as its latest meta-strategy,
uniform when it has none), a shipped population.json, a flat or high-level checkpoint path, a
Stage III refinement's checkpoint folder (its candidate: the high level copy, its drones running
the refined skills and those kept before, frozen), or a built-in high level (`bot`,
`paper_bot`, `random`). Each seed plays ``episodes`` episodes (half with each side serving
first, half in each seat; `workers.rallies.schedule`); the report gives wins, draws and losses
per side, both win rates (draws as half, and decisive) with 95% Wilson intervals per seed and
over all seeds, how the points ended and the rally statistics.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from league.evaluation.outcomes import over_seeds, point_ends, side_summary
from league.store import registry
from league.store.locations import found
from sim import cli_args
from sim.errors import UserError
from workers import checkpoint
from workers.population_file import load_population_side, member
from workers.rallies import rally_summary
from workers.rollout import Rollouts
from workers.sides import BUILT_IN, SIDE_HELP


@dataclass
class Contender:
    label: str
    states: list[dict]  # flat PolicyStates, or high-level specs (workers.hierarchy)
    weights: list[float]


def checkpoint_side(ref: str) -> Contender:
    manifest, _ = checkpoint.read_manifest(ref)
    kind = checkpoint.checkpoint_kind(manifest)
    if kind == "skill":
        raise UserError(f"{ref} is a checkpoint of the skill {manifest['skill']!r}; a side is " + SIDE_HELP)
    return Contender(f"{kind} checkpoint {ref}", [member(kind, ref)], [1.0])


def candidate_side(folder: str | Path) -> Contender:
    """A Stage III refinement's checkpoint folder (OUT/checkpoint-NNNNN: the high level copy and
    the skills it refined) as the candidate it saved: its drones run those skills, and the skills
    kept before that it played frozen (its entry in the refinement's OUT/evaluation.json)."""
    from workers.stage3 import candidate_spec

    folder = Path(folder)
    high_level = folder / "high_level.pt"
    manifest, _ = checkpoint.read_manifest(high_level)
    if checkpoint.checkpoint_kind(manifest) != "high_level":
        raise UserError(f"{high_level} is no high-level checkpoint; a Stage III checkpoint folder holds one")
    skills = {}
    for path in sorted(folder.glob("*.pt")):
        if path != high_level:
            checkpoint.load(path, skill=path.stem)  # refuses a file that is no checkpoint of that skill
            skills[path.stem] = str(path.resolve())
    cache = folder.parent / "evaluation.json"
    frozen = json.loads(cache.read_text()).get(folder.name, {}).get("frozen", {}) if cache.is_file() else {}
    # written with absolute locations: one from another checkout is found from its league folder
    frozen = {skill: found(path) for skill, path in frozen.items()}
    gone = sorted(path for path in frozen.values() if not Path(path).is_file())
    if gone:
        raise UserError(f"{folder}: the skills it played frozen are not there: {gone}")
    spec = candidate_spec({"high_level": str(high_level.resolve()), "skills": skills, "frozen": frozen})
    return Contender(f"Stage III candidate {folder} ({', '.join(sorted(spec['skills']))})", [spec], [1.0])


def candidate_training(high_level: str | Path) -> int | None:
    """The environment steps of training behind a Stage III candidate's high level: its
    refinement's steps at its checkpoint, those of each candidate it was built on at theirs (its
    manifest's `parent`, back to the Stage II high level it started from), and the training of that
    high level's population (its population.json: the `training` it states, else its members'
    steps). None when the chain cannot be followed to a population file."""
    chain = candidate_chain(high_level)
    if chain is None or not (chain[1].parent / "population.json").is_file():
        return None
    steps, root = chain
    return steps + stated_training(json.loads((root.parent / "population.json").read_text()))


def stated_training(population: dict[str, Any]) -> int:
    """The environment steps a population.json states for all the training behind it, else the
    sum of its members' steps (a file written before it stated them)."""
    return int(population.get("training", {}).get("env_steps")
               or sum(int(m.get("steps", 0)) for m in population["members"]))


def candidate_chain(high_level: str | Path) -> tuple[int, Path] | None:
    """(the refinements' environment steps, the high level they started from) of a Stage III
    candidate's high level, following its manifest's `parent` back to a high level that is no
    refinement's; None when a parent is missing."""
    from workers import highlevel

    steps, path = 0, Path(high_level)
    for _ in range(64):  # a chain of refinements, each built on the one before
        _, manifest = highlevel.load(path)
        meta = manifest.get("meta", {})
        if meta.get("stage") != 3 or "parent" not in meta:
            return steps, path
        steps += int(meta.get("steps", 0))
        path = Path(found(meta["parent"]))
        if not path.is_file():
            return None
    return None


def export_candidate(folder: str | Path, out: str | Path, started_from: dict[str, Any] | None = None
                     ) -> dict[str, Any]:
    """Writes OUT/population.json for a Stage III refinement's checkpoint folder: one member, the
    candidate it saved (its high level copy, its drones running the skills it refined and those it
    played frozen), with the training behind it by part and the skill pool of the population its
    chain started from. That population is the population.json beside the high level the chain
    starts from, else `started_from` ({"run", "population", "env_steps", "skill_pool"}, from the
    database). It then plays as the folder does."""
    from league.running.population_files import FILE, FORMAT, copy_skill
    from workers import highlevel

    folder, out = Path(folder), Path(out)
    [spec] = candidate_side(folder).states
    chain = candidate_chain(spec["path"])
    if chain is not None and (chain[1].parent / FILE).is_file():
        document = json.loads((chain[1].parent / FILE).read_text())
        started_from = {"run": document.get("run"), "population": document.get("population"),
                        "skill_pool": document.get("skill_pool", []),
                        "env_steps": stated_training(document)}
    if chain is None or started_from is None:
        raise UserError(f"{folder}: its chain of high levels does not lead back to a population file, so the "
                        "training behind it is unknown; export it with --candidate --run NAME from its database")
    refinements = chain[0]
    _, manifest = highlevel.load(spec["path"])
    meta = manifest.get("meta", {})
    cache = folder.parent / "evaluation.json"
    evaluated = json.loads(cache.read_text()).get(folder.name, {}) if cache.is_file() else {}
    out.mkdir(parents=True, exist_ok=True)
    sha = checkpoint.file_sha256(spec["path"])
    shutil.copyfile(spec["path"], out / f"{sha}.pt")
    entry = {"name": f"{folder.parent.name}-{folder.name}", "kind": "high_level", "stage": 3, "weight": 1.0,
             "steps": int(meta.get("steps", 0)), "wall_time_s": float(meta.get("wall_time_s", 0.0)),
             "win_rate_when_joining": evaluated.get("win_rate"), "checkpoint": f"{sha}.pt", "sha256": sha,
             "skills": {key: copy_skill(path, out) for key, path in sorted(spec["skills"].items())}}
    stage2 = int(started_from["env_steps"])
    document = {"format": FORMAT, "run": None, "population": "stage3-candidate", "solver": "fsp",
                "members": [entry], "source": str(folder),
                "started_from": {"run": started_from.get("run"), "population": started_from.get("population")},
                "training": {"env_steps": stage2 + refinements,
                             "parts": {str(started_from.get("population")): stage2, "refinements": refinements}},
                "meta_strategy_iteration": None, "skill_pool": started_from.get("skill_pool", [])}
    (out / FILE).write_text(json.dumps(document, indent=2) + "\n")
    return document


def is_candidate_folder(ref: str | Path) -> bool:
    return Path(ref).is_dir() and (Path(ref) / "high_level.pt").is_file()


def resolve(ref: str, engine_factory: Callable[[], sa.Engine]) -> Contender:
    """A side from a built-in name, a checkpoint path, a Stage III checkpoint folder, a policy id,
    or a population name (newest run first)."""
    if ref in BUILT_IN:
        return Contender(BUILT_IN[ref], [{"kind": ref}], [1.0])
    if Path(ref).is_file() and ref.endswith(".json"):
        return Contender(*load_population_side(ref))
    if Path(ref).is_file():
        return checkpoint_side(ref)
    if is_candidate_folder(ref):
        return candidate_side(ref)
    if Path(ref).exists():
        raise UserError(f"{ref} is a directory, not a checkpoint file or a Stage III checkpoint folder "
                        "(one with a high_level.pt); a side is " + SIDE_HELP)
    from league.store.db import read_session

    engine = engine_factory()
    with read_session(engine) as s:
        if ref.isdigit():
            if int(ref) > cli_args.ID_MAX:
                raise UserError(f"policy id {ref} is beyond the largest id a database holds ({cli_args.ID_MAX})")
            policy = registry.get_policy(s, int(ref))
            return Contender(f"policy {ref} ({policy.name})", [member(policy.kind, policy.checkpoint_path,
                                                                      policy.checkpoint_sha256, policy.meta)], [1.0])
        population = registry.find_population(s, ref)
        if population is None:
            raise UserError(f"{ref!r} is not a side: a side is " + SIDE_HELP)
        members, weights = registry.members_and_weights(s, population)
        if not members:
            raise UserError(f"population {ref!r} has no members")
        states = [member(p.kind, p.checkpoint_path, p.checkpoint_sha256, p.meta) for p in members]
        return Contender(f"population {ref} (run {population.run_id}, {len(members)} members)", states, weights)


def play_matchup(a: Contender, b: Contender, episodes: int, seeds: int, seed: int, games: int,
                 on_seed: Callable[[dict[str, Any]], None] = lambda _: None,
                 replays: str | Path | None = None, nthread: int = 1) -> dict[str, Any]:
    """`episodes` per seed; with `replays`, an MCAP file of every point in that folder."""
    rollouts = Rollouts(min(games, episodes), nthread=nthread)
    per_seed, counts, rally = [], [], Counter()
    files: list[str] = []
    for k in range(seeds):
        replay = None if replays is None else {"dir": str(replays), "rate": 1.0,
                                               "metadata": {"side_a": a.label, "side_b": b.label}}
        out = rollouts.play(a.states, a.weights, b.states, b.weights, episodes, seed + k, replay=replay)
        rally.update(out["rally"])
        files += [r["path"] for r in out["replays"]]
        w, d, l = out["wins"], out["draws"], out["losses"]
        counts.append({"wins": w, "draws": d, "losses": l, "fault_counts": out["fault_counts"]})
        row = {"seed": seed + k, "a": side_summary(w, d, l), "b": side_summary(l, d, w),
               "by_schedule": out["by_schedule"], "a_picks": out["a_picks"], "b_picks": out["b_picks"],
               "point_ends": point_ends(out["fault_counts"]),
               "rally": rally_summary(out["rally"]), "env_steps": out["env_steps"], "wall_s": round(out["wall_s"], 2)}
        per_seed.append(row)
        on_seed(row)
    merged = over_seeds(counts)
    faults = sum((Counter(c["fault_counts"]) for c in counts), Counter())
    return {
        "a": a.label, "b": b.label, "episodes_per_seed": episodes, "seeds": per_seed,
        "average": {"a_win_rate_mean": merged["win_rate_mean"], "a_win_rate_std": merged["win_rate_std"],
                    "a_decisive_rate_mean": merged["decisive_rate_mean"],
                    "a_decisive_rate_std": merged["decisive_rate_std"],
                    "a": side_summary(merged["wins"], merged["draws"], merged["losses"]),
                    "b": side_summary(merged["losses"], merged["draws"], merged["wins"])},
        "fault_counts": dict(sorted(faults.items())),
        "point_ends": merged["point_ends"],
        "rally": rally_summary(dict(rally)),
        **({"replays": {"dir": str(replays), "files": len(files)}} if replays is not None else {}),
    }
