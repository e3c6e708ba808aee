import os

from tests.ray_fixtures import set_loopback_env

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
set_loopback_env(os.environ)  # Ray on 127.0.0.1 only; must precede any import of ray

from tests.ray_fixtures import ray_cluster  # noqa: E402, F401  (the session's Ray, for every Ray test)
