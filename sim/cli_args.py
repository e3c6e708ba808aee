"""The types of the command line's numbers (argparse ``type=``): each refuses, naming the value and
what is accepted, what the command could not use, before any work starts.

Every count, thread number and duration has an upper bound: a number past what one machine can
hold or do in a session is a typo, and finding that out after hours (or 1,000 threads) is worse
than an error now. An integer is written as the help shows its default: 4000000, 4_000_000 or 4e6.
"""

from __future__ import annotations

import argparse
import decimal

SEED_MAX = 2**32 - 1  # numpy's and MuJoCo's seeds
ID_MAX = 2**63 - 1  # a database id (64-bit)
COUNT_MAX = 10**7  # episodes, steps per call and the like: more would not fit in memory at once
WORLDS_MAX = 65_536  # worlds stepped together
STEPS_MAX = 10**11  # environment steps of one training (the paper's longest is about 10**9)
THREADS_MAX = 256  # threads or CPUs of one process: more than a large machine's cores only contend
DURATION_MAX_S = 3_600.0  # a measuring time: an hour
SIMULATED_MAX_S = 600.0  # simulated time of one demo game: ten minutes, far past any point


def _number(text: str, what: str) -> decimal.Decimal:
    """``text`` as an exact decimal (digits, ``_`` between them, an exponent), finite."""
    try:
        value = decimal.Decimal(text.strip())
    except decimal.InvalidOperation:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if not value.is_finite():
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def integer(text: str) -> int:
    """An integer as the help writes one: ``4000000``, ``4_000_000`` or ``4e6`` (not ``4.5``)."""
    value = _number(text, "an integer (e.g. 4000000, 4_000_000 or 4e6)")
    if value != value.to_integral_value():
        raise argparse.ArgumentTypeError(f"must be an integer (e.g. 4000000, 4_000_000 or 4e6), got {text!r}")
    if value.adjusted() > 100:  # far past every bound here: not worth converting
        raise argparse.ArgumentTypeError(f"must be an integer of at most 100 digits, got {text!r}")
    return int(value)


def bounded_int(low: int, high: int, what: str = "an integer"):
    def parse(text: str) -> int:
        value = _number(text, f"{what} from {low:,} to {high:,}")
        if not low <= value <= high:  # compared exactly, before any conversion of a huge exponent
            raise argparse.ArgumentTypeError(f"must be {what} from {low:,} to {high:,}, got {text}")
        return integer(text)

    parse.__name__ = what.replace(" ", "_")  # argparse names the type in some messages
    return parse


def bounded_float(high: float, what: str = "a number"):
    """A number above 0 and at most ``high``."""
    def parse(text: str) -> float:
        value = _number(text, f"{what} above 0 and at most {high:,g}")
        if not 0 < value <= decimal.Decimal(high):
            raise argparse.ArgumentTypeError(f"must be {what} above 0 and at most {high:,g}, got {text}")
        return float(value)

    parse.__name__ = what.replace(" ", "_")
    return parse


def comma_separated(item):
    """A comma-separated list, each part parsed by ``item`` (one of the types here)."""
    def parse(text: str) -> list:
        parts = text.split(",")
        try:
            return [item(part) for part in parts]
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"each comma-separated part {exc}, got {text!r}") from None

    parse.__name__ = f"comma_separated_{item.__name__}"
    return parse


count = bounded_int(1, COUNT_MAX, "a count")
worlds = bounded_int(1, WORLDS_MAX, "a number of worlds")
seed = bounded_int(0, SEED_MAX, "a seed")
database_id = bounded_int(1, ID_MAX, "an id")
steps = bounded_int(1, STEPS_MAX, "a number of environment steps")
threads = bounded_int(1, THREADS_MAX, "a number of threads")
cpus = bounded_int(1, THREADS_MAX, "a number of CPUs")
seconds = bounded_float(DURATION_MAX_S, "a duration in seconds")
simulated_seconds = bounded_float(SIMULATED_MAX_S, "a simulated time in seconds")
