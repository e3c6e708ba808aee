"""Experiments and what is written of them: experiment presets (`experiments`), a run's finish
(`finish`), the reproduce plan (`reproduce`), exploitability evaluations and their benchmark
(`exploitability`, `exploitability_report`, `bench_exploiters`), and the report (`report`)."""
