"""The high levels a side of a matchup can name without a checkpoint (`workers.hierarchy` plays
them), and the kinds of high-level spec. Kept free of heavy imports: the CLI's help text reads it."""

BUILT_IN = {"bot": "a rule-based team that plays whole rallies",
            "paper_bot": "the paper's rule-based Bot: one exchange per point, then hover",
            "random": "a uniformly random high level"}
HIGH_LEVEL_KINDS = (*BUILT_IN, "high_level")
BUILT_IN_HELP = ", ".join(f"'{name}' ({what})" for name, what in BUILT_IN.items())
# what `hcsp eval matchup` takes for a side (policy ids and population names need the league database)
SIDE_HELP = ("a policy id, a population name, a population.json file, a flat or high-level checkpoint path, "
             "a Stage III checkpoint folder (a refinement's candidate), or " + BUILT_IN_HELP)
