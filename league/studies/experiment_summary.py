"""What an experiment recorded, read back: its matchups' win rates in both conventions with their
intervals and rally figures (`summary`), and an over-runs experiment's mean and spread over its
independent runs."""


from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from league.evaluation.outcomes import over_seeds
from league.running.matchup import (
    candidate_training,
    is_candidate_folder,
)
from league.store import registry
from league.store.db import read_session
from league.store.models import Job, Policy, Population, Run
from league.studies.entrants import single_policy
from league.studies.experiment_config import JOB_KIND, ExperimentConfig, Label, stored_experiment
from sim.errors import UserError


# ---------------------------------------------------------------------------------- reading
def summary(engine: sa.Engine, name: str) -> dict[str, Any]:
    """An experiment's figures from the database: per matchup W/D/L with a 95% interval, the
    win rate's mean and spread over seeds, and (Nash averaging) the mixture and each policy's
    and group's win rate against it."""
    from league.store.models import NashEvaluation

    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == name)).first()
        if run is None or "experiment" not in run.config:
            raise UserError(f"no experiment named {name!r} in this database")
        config = stored_experiment(run.config["experiment"])
        done = [j for j in s.scalars(sa.select(Job).where(Job.run_id == run.id, Job.kind == JOB_KIND)
                                     .order_by(Job.id)) if j.state == "done"]
        matchups = []
        for a, b in config.matchups():
            rows = [j.result for j in done if (j.payload["a"], j.payload["b"]) == (a, b)]
            matchups.append({"a": a, "b": b, "seeds": len(rows), **over_seeds(rows),
                             "env_steps": sum(r["env_steps"] for r in rows),
                             "wall_s": round(sum(r["wall_s"] for r in rows), 1),
                             "reused": sum("reused_from" in r for r in rows),
                             "rally": _mean_rally([r["rally"] for r in rows])})
        populations = {p.name: p for p in s.scalars(sa.select(Population).where(Population.run_id == run.id))}
        sides = []
        for label, ref in config.sides().items():
            members = [m.policy for m in populations[label].members] if label in populations else []
            own = registry.own_env_steps(members)
            behind = [int(m.meta["population_training_steps"]) for m in members
                      if "population_training_steps" in m.meta]
            sides.append({"label": label, "side": ref, "members": len(members), "env_steps": own,
                          # all the training behind the side (its population file's, or its members' own)
                          "training_steps": max(behind, default=None) or _training_in_file(ref) or own,
                          "wall_time_s": round(sum(float(m.meta.get("wall_time_s", 0.0)) for m in members), 1),
                          "source_runs": sorted({m.meta["source_run"] for m in members if m.meta.get("source_run")})})
        out: dict[str, Any] = {"name": name, "run_id": run.id, "kind": config.kind, "status": run.status,
                               "config": run.config["experiment"], "matchups": matchups, "sides": sides,
                               "complete": len(done) == len(config.matchups()) * config.seeds}
        evaluation = s.scalars(sa.select(NashEvaluation).where(NashEvaluation.run_id == run.id)
                               .order_by(NashEvaluation.id.desc())).first()
        if evaluation is not None:
            names = {p.id: p.name for p in s.scalars(sa.select(Policy).where(Policy.run_id == run.id))}
            groups = {p.id: p.name.removeprefix("group:") for p in
                      s.scalars(sa.select(Population).where(Population.run_id == run.id))}
            payoff, weights = np.asarray(evaluation.payoff), np.asarray(evaluation.weights)
            against = (payoff @ weights + 1.0) / 2.0  # each policy's win rate against the mixture
            labels = [names[i] for i in evaluation.policy_ids]
            scored = {groups[int(pid)]: {**r, "member_labels": [names[m] for m in r["member_ids"]],
                                         "spread": _spread(against, evaluation.policy_ids, r["member_ids"])}
                      for pid, r in evaluation.results.items()}
            out["nash"] = {
                "evaluation_id": evaluation.id, "labels": labels, "weights": weights.tolist(),
                "win_rates": ((payoff + 1.0) / 2.0).tolist(), "against_mixture": against.tolist(),
                "groups": scored, "runs": over_runs(config.runs, scored),
            }
    if config.kind == "over_runs":
        parts = independent_runs(engine, config)
        out["over_runs"] = {"opponent": config.opponent, "parts": parts, **_mean_and_spread(parts)}
        out["complete"] = not any("problem" in p for p in parts)
    return out


def independent_runs(engine: sa.Engine, config: ExperimentConfig) -> list[dict[str, Any]]:
    """An over_runs experiment's parts, one per experiment it names: that experiment's matchup
    against the opponent label (its figures and both sides' budgets), or a ``problem`` saying
    why there is none yet."""
    parts: list[dict[str, Any]] = []
    for name in config.of:
        try:
            theirs = summary(engine, name)
        except UserError:
            parts.append({"experiment": name, "problem": "is no experiment in this database"})
            continue
        found = [m for m in theirs["matchups"] if m["b"] == config.opponent]
        sides = {x["label"]: x for x in theirs["sides"]}
        if theirs["kind"] != "head_to_head":
            parts.append({"experiment": name, "problem": f"is a {theirs['kind']} experiment; over_runs takes "
                                                         "head_to_head ones"})
        elif not found:
            parts.append({"experiment": name, "problem": f"has no matchup against {config.opponent!r}"})
        elif found[0]["a"] != config.subject_label:
            parts.append({"experiment": name, "problem": f"plays {found[0]['a']!r}, not subject_label "
                                                         f"{config.subject_label!r}"})
        elif not theirs["complete"]:
            parts.append({"experiment": name, "problem": "is not finished"})
        else:
            m = found[0]
            parts.append({"experiment": name, **{k: m[k] for k in (
                "a", "b", "wins", "draws", "losses", "win_rate", "ci95", "decisive_rate", "decisive_ci95",
                "episodes")}, "seeds": m["seeds"], "sides": {"a": sides[m["a"]], "b": sides[m["b"]]}})
    return parts


def _mean_and_spread(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The parts' win rates (draws as half, and decisive): mean and spread (the standard deviation
    over the runs) of those with figures."""
    played = [p for p in parts if "problem" not in p]
    if not played:
        return {"runs": 0}
    decisive = _mean_spread([p["decisive_rate"] for p in played])
    return {"runs": len(played), **_mean_spread([p["win_rate"] for p in played]),
            "decisive_mean": decisive["mean"], "decisive_spread": decisive["spread"]}


def _training_in_file(ref: str) -> int | None:
    """The environment steps a side's population file (or a Stage III candidate's chain) states
    for all the training behind it, for sides registered before their rows held it; None without
    a file or the figure."""
    if is_candidate_folder(ref):
        return candidate_training(Path(ref) / "high_level.pt")
    path = Path(single_policy(ref)[0])
    if path.suffix != ".json" or not path.is_file():
        return None
    try:
        return int(json.loads(path.read_text())["training"]["env_steps"])
    except (ValueError, KeyError, TypeError):
        return None


def over_runs(runs: dict[Label, list[Label]], groups: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each set of independent runs' win rates against the mixture, their mean and their spread
    (the standard deviation over the runs); a run the evaluation has no group for is left out."""
    out = {}
    for name, labels in runs.items():
        present = [x for x in labels if x in groups]
        rates = [float(groups[x]["win_rate"]) for x in present]
        if rates:
            out[name] = {"runs": present, "win_rates": rates, **_mean_spread(rates)}
    return out


def _mean_spread(rates: list[float]) -> dict[str, float]:
    """Win rates of independent runs: their mean and spread (the standard deviation over the runs)."""
    return {"mean": float(np.mean(rates)), "spread": _std(rates)}


def _spread(against: Any, policy_ids: list[int], members: list[int]) -> float:
    """The standard deviation of a group's members' win rates against the mixture (0 for one, or
    for a scored side outside the set)."""
    return _std([against[policy_ids.index(m)] for m in members if m in policy_ids])


def _std(rates: list[float]) -> float:
    """The sample standard deviation of win rates (0 for fewer than two)."""
    return float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0


def _mean_rally(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Each figure's mean over the rows that hold it (a share of no points is None, and left out)."""
    keys = sorted({k for r in rows for k, v in r.items() if isinstance(v, int | float)})
    held = {k: [r[k] for r in rows if isinstance(r.get(k), int | float)] for k in keys}
    return {k: round(sum(v) / len(v), 4) for k, v in held.items()}
