"""The shipped Stage II population: it loads, its checkpoints match their sha256s, it was trained
on the shipped skill pool, and it plays as a side."""

import json

from league.cli import main
from workers import checkpoint
from workers.population_file import load_population_side

POPULATION = checkpoint.REPO / "checkpoints" / "league" / "stage2" / "population.json"


def test_the_shipped_population_loads_and_names_the_shipped_skills():
    document = json.loads(POPULATION.read_text())
    label, members, weights = load_population_side(POPULATION)  # checks every checkpoint's sha256
    assert len(members) == len(document["members"]) >= 2 and abs(sum(weights) - 1.0) < 1e-9
    assert members[0] == {"kind": "random"}  # Stage II starts from the random high level
    shipped = checkpoint.shipped_manifest()["skills"]
    assert {e["skill"]: e["sha256"] for e in document["skill_pool"]} == {
        e["skill"]: shipped[e["skill"]]["sha256"] for e in document["skill_pool"]}
    assert {"serve", "receive", "pass", "set", "attack", "goto"} <= {e["skill"] for e in document["skill_pool"]}


def test_the_shipped_population_plays_the_bot(capsys):
    assert main(["eval", "matchup", str(POPULATION), "bot", "--episodes", "4", "--seeds", "1", "--games", "4",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert sum(report["fault_counts"].values()) == 4 and report["a"].startswith("population file")


BASELINES = {"sp": 8, "fsp": 8, "psro_uniform": 4, "psro_nash": 4}


def test_the_shipped_flat_baselines_load_with_one_budget_and_play():
    for name, size in BASELINES.items():
        path = checkpoint.REPO / "checkpoints" / "league" / name / "population.json"
        document = json.loads(path.read_text())
        label, members, weights = load_population_side(path)  # checks every checkpoint's sha256
        assert len(members) == size and all("weights" in m for m in members) and abs(sum(weights) - 1.0) < 1e-9
        assert sum(m["steps"] for m in document["members"]) == 2_304_000
        assert document["solver"] == name
    sp = str(checkpoint.REPO / "checkpoints" / "league" / "sp" / "population.json")
    assert main(["eval", "matchup", sp, "random", "--episodes", "4", "--seeds", "1", "--games", "4"]) == 0


COPY_AVERAGE = checkpoint.REPO / "checkpoints" / "league" / "stage3_copy_average" / "population.json"
HEADLINE = checkpoint.REPO / "checkpoints" / "league" / "hcsp"


def test_the_headline_hcsp_policy_loads_and_its_manifest_says_how_to_remeasure_each_figure():
    _, members, weights = load_population_side(HEADLINE / "population.json")  # checks every checkpoint's sha256
    assert members and abs(sum(weights) - 1.0) < 1e-9
    manifest = (HEADLINE / "README.md").read_text()
    for command in ("hcsp eval experiment presets/experiments/hcsp_headline.toml",
                    "hcsp eval matchup checkpoints/league/hcsp/population.json paper_bot"):
        assert command in manifest
    assert "decisive" in manifest and "draws as half" in manifest


def test_the_headline_experiment_plays_the_headline_files():
    """`hcsp_headline.toml` plays the headline policy's own folder (its figures stay with those
    files when another policy replaces checkpoints/league/hcsp): the two hold the same networks."""
    import tomllib

    preset = tomllib.loads((checkpoint.REPO / "presets" / "experiments" / "hcsp_headline.toml").read_text())
    played = json.loads((checkpoint.REPO / preset["subject"]).read_text())
    shipped = json.loads((HEADLINE / "population.json").read_text())

    def networks(document: dict) -> list[tuple[str, dict[str, str]]]:
        return [(m["sha256"], {k: v["sha256"] for k, v in m.get("skills", {}).items()}) for m in document["members"]]

    assert networks(played) == networks(shipped) and shipped["training"] == played["training"]


def test_the_shipped_copy_average_stage3_plays_its_grown_pool_against_stage2(capsys):
    from workers.hierarchy import high_level_from_spec, pool_of

    document = json.loads(COPY_AVERAGE.read_text())
    _, [member], weights = load_population_side(COPY_AVERAGE)  # checks every checkpoint's sha256
    assert weights == [1.0] and [r["skill"] for r in member["refined"]] == ["set"]
    pool, _ = pool_of([member])
    assert pool.head_sizes == (6, 4, 4)  # SecPass grew by the refined Set
    assert high_level_from_spec(member, pool).policy.head_sizes == (6, 4, 4)
    shipped = checkpoint.shipped_manifest()["skills"]
    assert {e["skill"]: e["sha256"] for e in document["skill_pool"]} == {
        e["skill"]: shipped[e["skill"]]["sha256"] for e in document["skill_pool"]}
    refined = member["refined"][0]["path"]
    assert checkpoint.file_sha256(refined) != shipped["set"]["sha256"]
    assert main(["eval", "matchup", str(COPY_AVERAGE), str(POPULATION), "--episodes", "4", "--seeds", "1",
                 "--games", "4", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert sum(report["fault_counts"].values()) == 4
