"""A stored policy as a side that a worker plays, and shipped populations (`population.json`).

`member` turns a stored policy into its playable form: a flat `PolicyState`, or a high-level spec
(`workers.hierarchy`) with the grown skill pool it plays in and the networks its own drones run.
A population file is what `hcsp league export` writes: a folder with `population.json` and the
members' checkpoints, each listed with its sha256, its weight, its grown pool ("refined") and its
own skills ("skills"). `read_population_file` checks every checkpoint against its sha256 and
`load_population_side` plays it as a side (one member drawn per episode by its weight): a matchup
side, an opponent of `hcsp train high-level`, a target of `hcsp eval exploitability`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sim.errors import UserError
from sim.options import grown_pool
from workers import flat, highlevel
from workers.checkpoint import file_sha256
from workers.sides import BUILT_IN

FORMAT = 1
FILE = "population.json"


def member(kind: str, path: str | None, sha256: str | None = None, meta: dict | None = None) -> dict:
    """The playable form of a stored policy: a flat PolicyState or a high-level spec (a built-in
    high level, the random one, has no checkpoint)."""
    builtin = (meta or {}).get("builtin")
    if kind == "high_level" and builtin in BUILT_IN:
        return {"kind": builtin}
    if path is None:
        raise UserError(f"a {kind} policy without a checkpoint cannot play a matchup")
    if kind == "flat":  # its location beside it: what an exploiter's trainer names it by (`flat_spec`)
        return {**flat.load(path, sha256), "path": str(Path(path).resolve()), "sha256": sha256}
    if kind == "high_level":
        policy, _ = highlevel.load(path)  # refuses a bad file now, not on a worker
        # every location absolute: a database keeps them relative to the directory the league runs in
        refined = [{**r, "path": str(Path(r["path"]).resolve())} for r in (meta or {}).get("refined", [])]
        pool = grown_pool([(r["skill"], r["key"]) for r in refined])
        if not pool.fits(policy.head_sizes):
            raise UserError(f"{path}: heads {list(policy.head_sizes)} do not fit its skill pool "
                            f"{list(pool.head_sizes)} (a Stage III high level plays from its population.json)")
        # networks its own drones run instead (a Stage III candidate)
        skills = {key: str(Path(p).resolve()) for key, p in (meta or {}).get("skills", {}).items()}
        return {"kind": "high_level", "path": str(Path(path).resolve()), **({"refined": refined} if refined else {}),
                **({"skills": skills} if skills else {})}
    raise UserError(f"{path}: a {kind} policy cannot play a matchup; sides are flat or high-level policies")


def flat_spec(state: dict) -> dict:
    """A flat member (`member`'s PolicyState with its location) as a trainer's opponent spec:
    {"kind": "flat", "path", "sha256"}, which `workers.rollout` loads where it plays."""
    if "path" not in state:
        raise UserError("a flat policy without its checkpoint's location cannot be a trainer's opponent")
    return {"kind": "flat", "path": state["path"], "sha256": state.get("sha256") or file_sha256(state["path"])}


def member_meta(m: dict[str, Any]) -> dict[str, Any]:
    """What a member of a read population file plays besides its own checkpoint, as a policy row's
    meta holds it: its grown pool ("refined": skill, key, path) and its own skills ({key: path})."""
    refined = [{"skill": r["skill"], "key": r["key"], "path": r["path"]} for r in m.get("refined", [])]
    return {**({"refined": refined} if refined else {}), **({"skills": m["skill_paths"]} if m["skill_paths"] else {})}


def read_population_file(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A shipped population.json and its members, each checkpoint (and refined network) checked
    against its sha256 and given its absolute "path"."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
        members = document["members"]
        weights = [float(m["weight"]) for m in members]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{path} is not a population file (format {FORMAT}): {type(exc).__name__}: {exc}") from None
    if document.get("format") != FORMAT or not members or min(weights) < 0 or sum(weights) <= 0:
        raise UserError(f"{path}: a population file of format {FORMAT} with members and non-negative weights")
    out = []
    for m in members:
        m = dict(m)
        own = [{**entry, "key": key} for key, entry in m.get("skills", {}).items()]
        for r in [m, *m.get("refined", []), *own] if "builtin" not in m else []:
            checkpoint = path.parent / r["checkpoint"]
            if not checkpoint.is_file() or file_sha256(checkpoint) != r["sha256"]:
                raise UserError(f"{path}: member {m['name']!r}: {checkpoint} is missing or its sha256 differs")
            r["path"] = str(checkpoint.resolve())
        m["skill_paths"] = {r["key"]: r["path"] for r in own}
        out.append(m)
    return document, out


def load_population_side(path: str | Path) -> tuple[str, list[dict], list[float]]:
    """(label, members as playable sides, weights) of a shipped population.json."""
    document, members = read_population_file(path)
    sides = [member(m["kind"], None, meta={"builtin": m["builtin"]}) if "builtin" in m
             else member(m["kind"], m["path"], m["sha256"], meta=member_meta(m)) for m in members]
    weights = [float(m["weight"]) for m in members]
    total = sum(weights)
    label = f"population file {path} ({document.get('population')}, {len(members)} members)"
    return label, sides, [w / total for w in weights]
