"""The heatmap and learning-curve PNGs draw any name as it is written."""

import numpy as np
import pytest

from league.meta.heatmap import render_curves, render_heatmap

PNG = b"\x89PNG\r\n\x1a\n"
NAMES = ["$x^{$", "$" + "{" * 500 + "$", "a$b$c", "\\frac{$}{", "plain"]


@pytest.mark.parametrize("name", NAMES)
def test_math_markup_in_a_name_or_title_is_drawn_as_text(name):
    rates = np.array([[0.5, 0.7], [0.3, 0.5]])
    assert render_heatmap(rates, [name, "other"], f"{name}: win rates").startswith(PNG)
    assert render_curves({name: [(0, 0.2), (1, 0.6)]}, name, "steps", "rate").startswith(PNG)


def test_a_long_title_is_wrapped_not_cut():
    from league.meta.heatmap import _title

    title = "stage3-copy-average-vs-baselines / hcsp_and_psro_uniform_and_other_long_population_names: win rates"
    lines = _title(title, 4.5).splitlines()
    assert len(lines) > 1 and "".join(lines).replace(" ", "") == title.replace(" ", "")  # every character kept
    assert render_heatmap(np.full((2, 2), 0.5), ["a", "b"], title).startswith(PNG)
