"""hcsp's league room, in six packages, each importing only those before it:

- ``league.meta``: the meta-game's mathematics, pure (meta-solvers, PFSP matchmaking, heatmaps);
- ``league.store``: the database (engine, models, migrations) and what is kept in it (policies
  and populations, results, jobs, locations of files);
- ``league.evaluation``: what the results say (win-rate matrices, outcomes and their intervals,
  Nash averaging);
- ``league.running``: the running league (its config, the coordinator and planner, job kinds,
  refinement and the skill pool, matchups and population files);
- ``league.studies``: experiments and what is written of them (the reproduce plan, exploitability,
  the report);
- ``league.cli``: the ``hcsp`` command line and the league's commands.

``docs/architecture.md`` draws the packages and the imports between them from the code.
"""
