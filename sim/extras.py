"""Optional dependencies: which extra of the `hcsp` distribution installs each, and the error
that says so when one is missing.

The lowest room owns this so that `sim` (which needs only numpy and mujoco) and `league` (whose
PostgreSQL driver is optional) give the same advice. The extras themselves are declared in
pyproject.toml; tests/deploy/test_dependencies.py checks that this table agrees with them.
"""

from __future__ import annotations

import importlib
from types import ModuleType

EXTRA_OF = {
    "gymnasium": "envs",
    "pettingzoo": "envs",
    "psycopg": "postgres",
}


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message names it, what needs it, and the
    extra that installs it."""


def missing_extra(module: str, needed_by: str) -> MissingExtra:
    extra = EXTRA_OF[module]
    return MissingExtra(
        f"{needed_by} needs {module}, which is not installed: pip install 'hcsp[{extra}]' "
        f"(`make install` installs every extra)",
        name=module,
    )


def require(module: str, needed_by: str) -> ModuleType:
    """Import ``module`` (a key of ``EXTRA_OF``), or raise `MissingExtra` naming its extra."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        raise missing_extra(module, needed_by) from exc
