"""The running league: its config (`config`), the coordinator's loop (`coordinator`), the planner's
decisions (`planner`), the workers' liveness (`liveness`), the job kinds (`training_jobs`,
`evaluation_jobs`, `requests`), Stage III's refinements and the skill pool (`refinement`,
`skill_pool`), snapshots of the meta-game (`snapshot`), matchups between sides (`matchup`),
population files (`population_files`) and replays (`replays`)."""
