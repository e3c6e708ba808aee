"""The win-rate matrix as a PNG heatmap, as the paper draws it (row policy's win rate), and
learning curves as a PNG line plot."""

from __future__ import annotations

import io
import textwrap
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

ANNOTATE_MAX = 12  # print each cell's rate when the matrix is at most this wide
LABEL_MAX = 40  # name the rows and columns up to this many policies
LABEL_CHARS = 48  # a longer name is cut to this many characters on an axis


def _plain(text: str) -> str:
    """A name drawn as it is written: '$' would start matplotlib's math markup (which can fail to
    parse, or recurse without end on a deeply nested name)."""
    return text.replace("$", r"\$")


def _title(text: str, inches: float) -> str:
    return "\n".join(textwrap.wrap(_plain(text), width=max(int(inches * 9), 30), break_on_hyphens=False)) or " "


def render_heatmap(win_rates: np.ndarray, names: Sequence[str], title: str) -> bytes:
    """``win_rates: (n, n)`` with NaN for unplayed pairs (drawn grey)."""
    n = len(names)
    side = min(3.0 + 0.45 * n, 14.0)
    figure = Figure(figsize=(side + 1.5, side), dpi=100, layout="constrained")
    axes = figure.add_subplot()
    axes.set_title(_title(title, side + 1.5))
    if n == 0:
        axes.set_axis_off()
        axes.text(0.5, 0.5, "no policies yet", ha="center", va="center")
        return _png(figure)
    masked = np.ma.masked_invalid(win_rates)
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="#cccccc")
    image = axes.imshow(masked, cmap=cmap, vmin=0.0, vmax=1.0)
    figure.colorbar(image, ax=axes, label="row policy's win rate")
    if n <= LABEL_MAX:
        labels = [_plain(name if len(name) <= LABEL_CHARS else name[:LABEL_CHARS - 1] + "…") for name in names]
        axes.set_xticks(range(n), labels, rotation=60, ha="right", fontsize=8)
        axes.set_yticks(range(n), labels, fontsize=8)
    if n <= ANNOTATE_MAX:
        for i, j in np.ndindex(n, n):
            if not np.ma.is_masked(masked[i, j]):
                rate = float(masked[i, j])
                axes.text(
                    j,
                    i,
                    f"{rate:.2f}",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if abs(rate - 0.5) > 0.3 else "black",
                )
    return _png(figure)


def render_curves(series: dict[str, Sequence[tuple[float, float]]], title: str, xlabel: str, ylabel: str) -> bytes:
    """One line per named series of (x, y) points; y is a rate in [0, 1]."""
    figure = Figure(figsize=(8, 4.5), dpi=100, layout="constrained")
    axes = figure.add_subplot()
    for label, points in series.items():
        axes.plot([x for x, _ in points], [y for _, y in points], label=_plain(label), linewidth=1.2)
    axes.set(xlabel=xlabel, ylabel=ylabel, title=_title(title, 8), ylim=(-0.02, 1.02))
    axes.grid(alpha=0.3)
    if series:
        axes.legend(fontsize=7, loc="best")
    return _png(figure)


def _png(figure: Figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()
