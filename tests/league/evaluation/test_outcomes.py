"""Both win-rate conventions with their intervals, and how points ended, from fault counts."""

import pytest

from league.evaluation.outcomes import decisive_rate, flip, point_ends, point_ends_text, side_summary


def test_both_conventions_with_their_intervals():
    s = side_summary(56, 670, 774)  # a policy that draws often: the conventions differ a lot
    assert s["win_rate"] == pytest.approx((56 + 335) / 1500)
    assert s["decisive_rate"] == pytest.approx(56 / 830)
    assert s["ci95"][0] < s["win_rate"] < s["ci95"][1]
    assert s["decisive_ci95"][0] < s["decisive_rate"] < s["decisive_ci95"][1]
    assert s["decisive_ci95"][1] < s["ci95"][0]  # told apart: the decisive rate is far lower here
    # without draws the two agree
    clean = side_summary(303, 0, 97)
    assert clean["win_rate"] == pytest.approx(clean["decisive_rate"]) == pytest.approx(0.7575)
    assert clean["ci95"] == clean["decisive_ci95"]


def test_no_decisive_point_is_one_half_with_the_vacuous_interval():
    assert decisive_rate(0, 0) == 0.5
    s = side_summary(0, 12, 0)
    assert s["win_rate"] == 0.5 and s["decisive_rate"] == 0.5 and s["decisive_ci95"] == [0.0, 1.0]
    assert side_summary(0, 0, 0)["win_rate"] is None


def test_point_ends_group_each_reason_by_the_side_that_lost_the_point():
    faults = {"a:ball_landed": 49, "b:ball_landed": 301, "a:drone_crossed_net": 25, "time_limit": 7,
              "b:ball_out": 3, "a:ball_out": 10}
    ends = point_ends(faults)
    assert list(ends) == ["time_limit", "ball_landed", "ball_out", "drone_crossed_net"]  # table order
    assert ends["ball_landed"] == {"a": 49, "b": 301} and ends["time_limit"] == {"draw": 7}
    assert sum(sum(c.values()) for c in ends.values()) == sum(faults.values())
    assert point_ends(flip(faults))["ball_landed"] == {"a": 301, "b": 49}
    assert flip(flip(faults)) == faults
    text = point_ends_text(ends, "hcsp", "paper_bot")
    assert text.startswith("time limit 7; landed in court: hcsp 49, paper_bot 301; out: hcsp 10, paper_bot 3")
    assert "drone crossed the net: hcsp 25" in text
    assert point_ends_text({}) == "no points"


def test_a_fault_key_that_is_no_reason_is_refused_by_name():
    with pytest.raises(ValueError, match="'a:ball_lost'"):
        point_ends({"a:ball_lost": 1})
    with pytest.raises(ValueError, match="'c:ball_out'"):
        point_ends({"c:ball_out": 1})
