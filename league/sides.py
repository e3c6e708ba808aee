"""A stored policy as a side that a worker plays: a flat `PolicyState`, or a high-level spec
(`workers.hierarchy`) with the grown skill pool it plays in."""

from __future__ import annotations

from pathlib import Path

from sim.errors import UserError
from sim.options import grown_pool
from workers import flat, highlevel
from workers.sides import BUILT_IN


def member(kind: str, path: str | None, sha256: str | None = None, meta: dict | None = None) -> dict:
    """The playable form of a stored policy: a flat PolicyState or a high-level spec (a built-in
    high level, the random one, has no checkpoint)."""
    builtin = (meta or {}).get("builtin")
    if kind == "high_level" and builtin in BUILT_IN:
        return {"kind": builtin}
    if path is None:
        raise UserError(f"a {kind} policy without a checkpoint cannot play a matchup")
    if kind == "flat":
        return flat.load(path, sha256)
    if kind == "high_level":
        policy, _ = highlevel.load(path)  # refuses a bad file now, not on a worker
        refined = list((meta or {}).get("refined", []))
        pool = grown_pool([(r["skill"], r["key"]) for r in refined])
        if not pool.fits(policy.head_sizes):
            raise UserError(f"{path}: heads {list(policy.head_sizes)} do not fit its skill pool "
                            f"{list(pool.head_sizes)} (a Stage III high level plays from its population.json)")
        skills = dict((meta or {}).get("skills", {}))  # networks its own drones run instead (a Stage III candidate)
        return {"kind": "high_level", "path": str(Path(path).resolve()), **({"refined": refined} if refined else {}),
                **({"skills": skills} if skills else {})}
    raise UserError(f"{path}: a {kind} policy cannot play a matchup; sides are flat or high-level policies")
