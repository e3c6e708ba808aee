"""The report's first screen: the headline policy (the first run the report names) against every
opponent it met, in both conventions beside the paper's figure, with the training budgets behind
each row, and the exploitability of every evaluated target. The detail of every experiment
follows it in the report."""

from __future__ import annotations

from typing import Any


def summary_lines(runs: list[str], headline: list[dict[str, str]], exploited: list[dict[str, Any]] | None) -> list[str]:
    named = f" ({runs[0]})" if runs else None  # the rows name their run (`report._named_by_run`)
    rows = [{**h, "what": h["what"].removesuffix(named)} for h in headline if named and h["what"].endswith(named)]
    if not rows and not exploited:
        return []
    lines = ["## Summary", ""]
    if rows:
        lines += [f"The headline, `{runs[0]}`, against each opponent it met (the tables below have every "
                  "experiment, and each row's opponent exactly):", "",
                  "| what | ours, decisive [95%] | ours, draws as half [95%] | the paper | budget: environment steps "
                  "of training, ours / theirs |", "|---|---|---|---|---|"]
        lines += [f"| {h['what']} | {h['decisive']} | {h['ours']} | {h['paper']} | {h['budget']} |" for h in rows]
        lines.append("")
    if exploited:
        from league.studies.exploitability_report import summary_table

        lines += [*summary_table(exploited), ""]
    return lines
