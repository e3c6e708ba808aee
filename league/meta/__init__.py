"""The meta-game's mathematics, pure (numpy and scipy, nothing of the league's): the meta-solvers
(`solvers`), PFSP and exploiter matchmaking (`matchmaking`), the heatmap drawing (`heatmap`) and
the solvers' benchmark (`bench_solvers`)."""
