"""The high level's action table: head sizes, skills, option lookups and bad options."""

import pytest

from sim.errors import UserError
from sim.options import ATT, DEFAULT_POOL, FIRST_PASS, SEC_PASS, Option, SkillPool


def test_the_paper_table_has_heads_of_six_three_and_four():
    assert DEFAULT_POOL.head_sizes == (6, 3, 4)
    assert [o.name for o in FIRST_PASS] == ["goto_left", "goto_middle", "goto_right", "pass_left", "pass_right",
                                            "hover"]
    assert {o.skill for o in SEC_PASS} == {"goto", "set", "set_hover"}
    assert [o.side for o in ATT if o.skill == "attack"] == [0, 1]
    # the serve override's skills are part of every pool
    assert {"serve", "serve_hover", "receive", "goto"} <= set(DEFAULT_POOL.skills())
    assert len(DEFAULT_POOL.skills()) == len(set(DEFAULT_POOL.skills()))


def test_a_grown_pool_has_a_bigger_head():
    grown = SkillPool((FIRST_PASS, (*SEC_PASS, Option("set_v2", "set")), ATT))
    assert grown.head_sizes == (6, 4, 4) and grown.index(1, "set_v2") == 3


def test_bad_options_and_pools_are_refused_by_name():
    with pytest.raises(UserError, match="'pass_up': pass needs a side"):
        Option("pass_up", "pass")
    with pytest.raises(UserError, match="'wait': the position skill goto needs a target"):
        Option("wait", "goto")
    with pytest.raises(UserError, match="one non-empty head per role"):
        SkillPool((FIRST_PASS, SEC_PASS))
    with pytest.raises(UserError, match="SecPass has no option 'block'"):
        DEFAULT_POOL.index(1, "block")
