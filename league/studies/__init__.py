"""Experiments and what is written of them: an experiment's preset (`experiment_config`), its
sides (`entrants`), its running and storing (`experiments`) and what it recorded, read back
(`experiment_summary`); a run's finish (`finish`), the reproduce plan (`reproduce`),
exploitability evaluations and their benchmark (`exploitability`, `exploitability_report`,
`bench_exploiters`), and the report (`report`, its first screen in `report_summary`, a league run's section in
`report_league` and what every part shares in `sections`)."""
