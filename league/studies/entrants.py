"""An experiment's sides (entrants): what a label names (a population.json, one member of it, a
checkpoint, a Stage III candidate, a built-in), resolved into what plays, with the fingerprint
that says two sides play the same by content (every file they load, by its sha256)."""


from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from league.meta.solvers import SOLVERS
from league.running.matchup import (
    BUILT_IN,
    Contender,
    candidate_side,
    candidate_training,
    checkpoint_side,
    is_candidate_folder,
)
from league.studies.experiment_config import Label
from sim.errors import UserError
from workers.sides import BUILT_IN_HELP


# ------------------------------------------------------------------------------------ sides
@dataclass
class Entrant:
    """A side as played (``contender``) and as registered: its members' rows and the group its
    Nash-averaging score belongs to."""

    label: Label
    contender: Contender
    members: list[dict[str, Any]]  # register_policy keywords per member
    solver: str
    group: str

    @cached_property
    def fingerprint(self) -> str:
        return fingerprint(self.contender)


def fingerprint(contender: Contender) -> str:
    """The sha256 of what a side plays: its members' specs and weights, every file they name
    replaced by the file's sha256 (so a side moved to another folder keeps it), the weights of a
    flat policy by their tensors, and the shipped skills its drones run unless it names others."""
    import torch

    from workers.checkpoint import file_sha256, shipped_manifest

    def canonical(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(k): canonical(v) for k, v in sorted(value.items())}
        if isinstance(value, list | tuple):
            return [canonical(v) for v in value]
        if isinstance(value, torch.Tensor):
            array = value.detach().cpu().contiguous().numpy()
            return f"tensor {array.dtype} {list(array.shape)} {hashlib.sha256(array.tobytes()).hexdigest()}"
        if isinstance(value, str) and len(value) < 4096 and Path(value).is_file():
            return f"file {file_sha256(value)}"
        if value is None or isinstance(value, bool | int | float | str):
            return value
        return repr(value)

    skills = {name: entry.get("sha256") for name, entry in shipped_manifest()["skills"].items()}
    weights = [round(float(w), 12) for w in contender.weights]
    text = json.dumps({"states": canonical(contender.states), "weights": weights, "shipped_skills": skills},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def single_policy(ref: str) -> tuple[str, str | None]:
    """``FILE#NAME`` -> (FILE, NAME); anything else -> (ref, None)."""
    if "#" in ref and ref.split("#", 1)[0].endswith(".json"):
        path, name = ref.split("#", 1)
        return path, name
    return ref, None


def entrant(label: Label, ref: str, kind: str) -> Entrant:
    """A side of a head-to-head experiment (all of a population file), or one policy of a
    Nash-averaging experiment (one member of it)."""
    from workers.checkpoint import file_sha256

    path, name = single_policy(ref)
    if path.endswith(".json") and Path(path).is_file():
        return _from_population_file(label, path, name, whole=kind == "head_to_head" and name is None)
    if name is not None:
        raise UserError(f"{label}: {path!r} is not a population file; FILE#NAME names a member of one")
    if ref in BUILT_IN:
        row = {"name": label, "kind": "high_level", "meta": {"side": ref, "builtin": ref}}
        return Entrant(label, Contender(BUILT_IN[ref], [{"kind": ref}], [1.0]), [row], "fsp", label)
    if is_candidate_folder(ref):
        contender = candidate_side(ref)
        [spec] = contender.states
        behind = candidate_training(spec["path"])
        row = {"name": label, "kind": "high_level", "checkpoint_path": spec["path"],
               "checkpoint_sha256": file_sha256(spec["path"]),
               "meta": {"side": ref, "skills": spec["skills"],
                        **({"population_training_steps": behind} if behind is not None else {})}}
        return Entrant(label, contender, [row], "fsp", label)
    if not Path(ref).is_file():
        raise UserError(f"{label}: {ref!r} is not a side of an experiment: " + SIDE_HELP)
    contender = checkpoint_side(ref)  # reads the manifest once, refusing a skill's checkpoint
    policy_kind = "high_level" if contender.states[0].get("kind") == "high_level" else "flat"
    row = {"name": label, "kind": policy_kind, "checkpoint_path": str(Path(ref).resolve()),
           "checkpoint_sha256": file_sha256(ref), "meta": {"side": ref}}
    return Entrant(label, contender, [row], "fsp", label)


SIDE_HELP = ("a population.json (FILE#NAME: one member of it), a flat or high-level checkpoint path, a Stage III "
             "checkpoint folder (a refinement's candidate), or " + BUILT_IN_HELP)


def _from_population_file(label: Label, path: str, name: str | None, whole: bool) -> Entrant:
    from workers.population_file import load_population_side, read_population_file

    document, members = read_population_file(path)
    _, states, weights = load_population_side(path)
    rows = []
    for m in members:
        rows.append({"name": f"{label}:{m['name']}", "kind": m["kind"], "stage": m.get("stage"),
                     "checkpoint_path": m.get("path"), "checkpoint_sha256": m.get("sha256"),
                     "meta": {"side": f"{path}#{m['name']}", "env_steps": m.get("steps", 0),
                              "wall_time_s": m.get("wall_time_s", 0.0), "source_run": document.get("run"),
                              **({"population_training_steps": int(document["training"]["env_steps"])}
                                 if "training" in document else {}),
                              **({"builtin": m["builtin"]} if "builtin" in m else {})}})
    solver = document.get("solver") if document.get("solver") in SOLVERS else "fsp"
    group = str(document.get("population") or Path(path).parent.name)
    if whole:
        contender = Contender(f"population file {path}", states, weights)
        return Entrant(label, contender, rows, solver, group)
    names = [m["name"] for m in members]
    if name is None:
        k = max(range(len(members)), key=lambda i: (weights[i], i))  # the largest weight, the newest on a tie
    elif name in names:
        k = names.index(name)
    else:
        raise UserError(f"{label}: {path} has no member {name!r}; its members: {', '.join(names)}")
    contender = Contender(f"{names[k]} of {path}", [states[k]], [1.0])
    return Entrant(label, contender, [{**rows[k], "name": label}], solver, group)


