"""docs/architecture.md's pictures are drawn from the code's own imports, and the league's
packages import only those before them in their order.

The rooms' picture and the league packages' are Mermaid graphs, each edge an import from one part
into another (its count: the modules that import across). When the code changes them, this test
fails and says how to draw them again: `python -m tests.test_architecture` writes both into the
document between their markers.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from tests.test_imports import ROOMS, import_graph

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
# league's packages, lowest first: each may import only those before it
ORDER = ("meta", "store", "evaluation", "running", "studies", "cli")


def part_edges(graph: dict[str, set[str]], part) -> dict[tuple[str, str], int]:
    """(from, to) -> the modules of `from` importing something of `to`, by `part(module)`."""
    edges: dict[tuple[str, str], set[str]] = {}
    for module, targets in graph.items():
        for target in targets:
            a, b = part(module), part(target)
            if a and b and a != b:
                edges.setdefault((a, b), set()).add(module)
    return {edge: len(modules) for edge, modules in edges.items()}


def league_package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "league" and len(parts) > 1 else None


def mermaid(nodes: list[str], edges: dict[tuple[str, str], int], label) -> str:
    lines = ["```mermaid", "flowchart TD"]
    lines += [f"    {n}[\"{label(n)}\"]" for n in nodes]
    lines += [f"    {a} -->|{count}| {b}" for (a, b), count in sorted(edges.items(),
                                                                      key=lambda e: (nodes.index(e[0][0]),
                                                                                     nodes.index(e[0][1])))]
    return "\n".join([*lines, "```"])


def pictures() -> dict[str, str]:
    graph = import_graph(ROOT, ROOMS)
    rooms = part_edges(graph, lambda m: m.split(".")[0])
    league = part_edges(graph, league_package)
    top_down = list(reversed(ORDER))
    return {"rooms": mermaid(["api", "league", "workers", "sim"], rooms, lambda n: f"{n}/"),
            "league": mermaid(top_down, league, lambda n: f"league.{n}")}


def marked(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- {name} picture: drawn by python -m tests.test_architecture -->\n)(.*?)(\n<!-- end -->)",
                      re.S)


def test_the_pictures_are_the_code_s_imports():
    text = DOC.read_text()
    for name, picture in pictures().items():
        found = marked(name).search(text)
        assert found, f"docs/architecture.md has no {name} picture between its markers"
        assert found.group(2) == picture, (f"docs/architecture.md's {name} picture is stale: run "
                                           "python -m tests.test_architecture")


def test_league_packages_import_only_those_before_them():
    graph = import_graph(ROOT, ("league",))
    loose = sorted(m for m in graph if m != "league" and league_package(m) is None)
    assert loose == [], f"league modules outside its packages: {loose}"
    assert {league_package(m) for m in graph} - {None} == set(ORDER)
    against = {edge: n for edge, n in part_edges(graph, league_package).items()
               if ORDER.index(edge[1]) > ORDER.index(edge[0])}
    assert against == {}, f"imports against the order {ORDER}: {against}"


def test_the_rooms_import_downwards_only():
    order = ("sim", "workers", "league", "api")
    against = {edge: n for edge, n in part_edges(import_graph(ROOT, ROOMS), lambda m: m.split(".")[0]).items()
               if order.index(edge[1]) > order.index(edge[0])}
    assert against == {}, f"rooms importing upwards: {against}"


if __name__ == "__main__":
    text = DOC.read_text()
    for name, picture in pictures().items():
        text, n = marked(name).subn(lambda m, p=picture: m.group(1) + p + m.group(3), text)
        if n != 1:
            sys.exit(f"docs/architecture.md: no {name} picture markers")
    DOC.write_text(text)
    print("drew docs/architecture.md's pictures")
