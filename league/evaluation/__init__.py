"""What the results say: the win-rate matrix and its intervals (`matrix`), a matchup's outcomes and
rally figures (`outcomes`), and Nash averaging over a matrix (`nash_averaging`)."""
