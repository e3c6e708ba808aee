"""What every part of the report shares: a section (a title and its Markdown lines), the one way
a rate is written (a percent with one decimal, its 95% interval in brackets), and the paper's
budgets that the budget sentences compare ours with."""

from __future__ import annotations

from dataclasses import dataclass, field

# The paper's budgets (docs/numbers.md), for the sentences that compare ours with them.
PAPER_EPISODES, PAPER_SEEDS = 500, 3
PAPER_BEST_RESPONSE_MAX_STEPS = 163_840_000
PAPER_REFINEMENT_STEPS = 4000 * 32_768
FAR_BELOW = 10.0  # "far below": the paper's budget is at least this many times ours
TRAIN_KINDS = ("train_flat", "train_high_level", "refine_skill")


@dataclass
class Section:
    title: str
    lines: list[str] = field(default_factory=list)


def percent(rate: float | None) -> str:
    """``0.9481`` as ``94.8%``; no rate as ``-``."""
    return "-" if rate is None else f"{100 * rate:.1f}%"


def interval(ci: list[float]) -> str:
    """A 95% interval as ``[93.6, 95.8]`` (percent)."""
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def mean_spread(mean: float | None, spread: float) -> str:
    """A mean over seeds or runs with its spread: ``11.0% ± 1.1`` (percent points)."""
    return f"{percent(mean)} ± {100 * spread:.1f}"
