"""The types of the command line's numbers (argparse ``type=``): each refuses, naming the value and
what is accepted, what the command could not use, before any work starts."""

from __future__ import annotations

import argparse
import math

SEED_MAX = 2**32 - 1  # numpy's and MuJoCo's seeds
ID_MAX = 2**63 - 1  # a database id (64-bit)
COUNT_MAX = 10**7  # episodes, steps per call and the like: more would not fit in memory at once
WORLDS_MAX = 65_536  # worlds stepped together


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def bounded_int(low: int, high: int, what: str = "an integer"):
    def parse(text: str) -> int:
        value = _int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be {what} from {low:,} to {high:,}, got {text}")
        return value

    parse.__name__ = what.replace(" ", "_")  # argparse names the type in some messages
    return parse


positive_int = bounded_int(1, ID_MAX, "a positive integer")
count = bounded_int(1, COUNT_MAX, "a count")
worlds = bounded_int(1, WORLDS_MAX, "a number of worlds")
seed = bounded_int(0, SEED_MAX, "a seed")
database_id = bounded_int(1, ID_MAX, "an id")


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value
