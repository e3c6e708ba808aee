"""`hcsp replay chain`: how a team's hits went on in live play, read from a folder of replays.

For every hit of one side's team but the serve, by the role of the drone that made it
(FirstPass, SecPass, Att), what came next in that point: a hit of a team mate ("to SecPass"),
the ball crossing the net (then: the point ended untouched, or the other team touched it and the
point ended, or the ball came back to this team), or the point's end. A skill refined in live play
may fail the Stage I task it was trained on and still hand the ball on in the game; this is the
game's measure of it.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader

from sim.errors import UserError
from sim.spec import ROLES, WorldSpec
from workers.replay import METADATA_NAME
from workers.replay_read import DECODE_ERRORS, unreadable

SIDES = ("a", "b")


def _events(path: Path) -> tuple[dict[str, str], list[dict]]:
    """A replay's metadata and its /events messages (nothing else is decoded)."""
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            metadata: dict[str, str] = {}
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    metadata.update(record.metadata)
            events = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/events"])]
    except DECODE_ERRORS as exc:
        raise unreadable(path, exc) from None
    return metadata, events


def _result(point: dict, team: int) -> str:
    if point.get("winner") is None:
        return "drawn"
    return "won" if int(point["winner"]) == team else "lost"


def drone_roles(spec: WorldSpec) -> dict[int, str]:
    """Each drone's role: its place among its team's drones, in body order."""
    seen: Counter = Counter()
    roles = {}
    for drone, team in enumerate(spec.teams):
        roles[drone], seen[team] = ROLES[seen[team]], seen[team] + 1
    return roles


def point_chain(events: list[dict], team: int, roles: dict[int, str]) -> list[tuple[str, str]]:
    """(role, what came next) for each of `team`'s hits in one point's events, the serve left out;
    `roles`: each drone's (`drone_roles`)."""
    points = [e for e in events if e.get("type") == "point"]
    if not points:
        return []
    result = _result(points[-1], team)
    sequence = [e for e in events if e.get("type") in ("hit", "net_crossing")]
    hits = [i for i, e in enumerate(sequence) if e["type"] == "hit"]
    out = []
    for i in hits[1:]:  # the first hit of a point is its serve
        hit = sequence[i]
        if int(hit["team"]) != team:
            continue
        role = roles[int(hit["drone"])]
        rest = sequence[i + 1:]
        if not hit.get("legal", True):
            out.append((role, f"illegal hit, point {result}"))
        elif not rest:
            out.append((role, f"point ends: {points[-1].get('reason')}, {result}"))
        elif rest[0]["type"] == "hit" and int(rest[0]["team"]) == team:
            out.append((role, f"to {roles[int(rest[0]['drone'])]}"))
        elif rest[0]["type"] == "hit":
            out.append((role, f"touched by the other team at once, point {result}"))
        else:  # over the net
            later = [x for x in rest[1:] if x["type"] == "hit"]
            back = any(int(x["team"]) == team for x in later)
            out.append((role, "over the net, came back" if back else
                        f"over the net, {'touched' if later else 'untouched'}, point {result}"))
    return out


def hit_chain(folder: str | Path, side: str = "a") -> dict:
    """Every replay in `folder` (``*.mcap``): per role of `side`'s team, its hits and what came next."""
    if side not in SIDES:
        raise UserError(f"side {side!r}: one of {', '.join(SIDES)} (side a is the first side of the matchup)")
    folder = Path(folder)
    files = sorted(folder.glob("*.mcap")) if folder.is_dir() else []
    if not files:
        raise UserError(f"no MCAP replays (*.mcap) in {folder}; `hcsp eval matchup A B --replays DIR` writes them")
    roles = drone_roles(WorldSpec())
    counts = {role: Counter() for role in ROLES}
    points = 0
    for path in files:
        metadata, events = _events(path)
        if "side_a_team" not in metadata:
            raise UserError(f"{path}: its metadata names no side_a_team, so the side's team is unknown")
        team = int(metadata["side_a_team"]) if side == "a" else 1 - int(metadata["side_a_team"])
        for role, what in point_chain(events, team, roles):
            counts[role][what] += 1
        points += 1
    return {"folder": str(folder), "side": side, "points": points,
            "roles": {role: {"hits": sum(c.values()), "next": dict(c.most_common())} for role, c in counts.items()}}
