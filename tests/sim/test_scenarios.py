"""Every rule of docs/rules.md by a scenario from sim/scenarios, and each mirrored to the other team."""

import json

import pytest

from league.cli import main
from sim.errors import UserError
from sim.referee import Reason
from sim.scenario import SCENARIO_DIR, load_scenario, mirror_scenario, parse_scenario, run_scenario

FILES = sorted(SCENARIO_DIR.glob("*.toml"))


def test_there_is_a_scenario_for_every_rule_and_each_says_what_to_expect():
    reasons = {load_scenario(f).expect.reason for f in FILES}
    assert reasons >= set(Reason) - {Reason.PHYSICS_DIVERGED}


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_scenario_ends_as_expected(path):
    scenario = load_scenario(path)
    result = run_scenario(scenario).as_dict()
    assert scenario.expect.mismatches(result) == []


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_mirrored_scenario_gives_the_mirrored_outcome(path):
    scenario = load_scenario(path)
    result = run_scenario(scenario).as_dict()
    mirrored = run_scenario(mirror_scenario(scenario)).as_dict()
    assert mirror_scenario(scenario).expect.mismatches(mirrored) == []
    assert mirrored["time_s"] == pytest.approx(result["time_s"], abs=0.0021)


def test_legal_three_touch_possession_does_not_end_the_point():
    result = run_scenario(load_scenario(SCENARIO_DIR / "legal_three_touch_rally.toml")).as_dict()
    assert result["reason"] == "time_limit" and result["touches"] == [3, 0] and result["hits"][:3] == [1, 1, 1]


def test_a_resting_ball_is_one_hit_not_fifty():
    result = run_scenario(load_scenario(SCENARIO_DIR / "debounce_resting_ball.toml")).as_dict()
    assert result["hits"] == [1, 0, 0, 0, 0, 0]


def test_fault_is_timed_at_its_physics_substep_not_the_control_step():
    # drone_low: free fall from 0.6 m to 0.3 m takes sqrt(2 * 0.3 / 9.81) = 0.247 s (plus drag, motor lag)
    result = run_scenario(load_scenario(SCENARIO_DIR / "drone_low.toml")).as_dict()
    steps = result["time_s"] / 0.02
    assert 0.240 <= result["time_s"] <= 0.256
    assert abs(steps - round(steps)) > 1e-6  # not on a control-step boundary


def test_scenario_command_prints_json_and_fails_on_a_mismatch(tmp_path, capsys):
    assert main(["sim", "scenario", str(SCENARIO_DIR / "ball_out.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["winner"] == 1 and out["reason"] == "ball_out" and out["mismatches"] == []
    wrong = tmp_path / "wrong.toml"
    wrong.write_text((SCENARIO_DIR / "ball_out.toml").read_text().replace("winner = 1", "winner = 0"))
    assert main(["sim", "scenario", str(wrong), "--json"]) == 1


@pytest.mark.parametrize(
    "data, names",
    [
        ({"ball": {"pos": [0, 0]}}, "ball.pos"),
        ({"ball": {"pos": [0, 0, 1]}, "drones": {"7": {"pos": [0, 0, 1]}}}, "drones.7"),
        ({"ball": {"pos": [0, 0, 1]}, "drones": {"1": {"pos": [0, 0, 1], "thrust": "max"}}}, "drones.1.thrust"),
        ({"ball": {"pos": [0, 0, 1]}, "speed": 3}, "speed"),
        ({"ball": {"pos": [0, 0, 1]}, "time_limit": 40}, "time_limit"),
        ({"ball": {"pos": [0, 0, 1]}, "rules": {"turn": 2}}, "rules.turn"),
        ({"ball": {"pos": [0, float("nan"), 1]}}, "ball.pos.1: Input should be a finite number"),
        ({"ball": {"pos": [0, 0, 1], "vel": [float("inf"), 0, 0]}}, "ball.vel.0: Input should be a finite number"),
        ({"ball": {"pos": [0, 0, 1]}, "drones": {"2": {"pos": [0, 0, 1], "quat": [float("nan"), 0, 0, 0]}}},
         "drones.2.quat.0: Input should be a finite number"),
        ({"ball": {"pos": [0, 0, 1]}, "time_limit": float("nan")}, "time_limit: Input should be a finite number"),
    ],
)
def test_bad_scenarios_name_the_key(data, names):
    with pytest.raises(UserError, match=names.replace(".", r"\.")):
        parse_scenario(data)


def test_unparseable_file_is_a_clear_error(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[ball\npos = 1")
    with pytest.raises(UserError, match="not valid TOML"):
        load_scenario(path)
