"""The api room's commands: `hcsp api` serves the league database; `hcsp bench api` loads it."""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
from pathlib import Path

from api.auth import TOKEN_ENV, check_token
from api.body_limit import DEFAULT_MAX_BODY_BYTES
from league.cli import cli_args
from league.store.errors import UserError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
LOG_LEVELS = ("critical", "error", "warning", "info", "debug")


def register(add) -> None:
    serve = add(None, "api", "serve the league database over HTTP: JSON API, OpenAPI docs at /docs, dashboard at /")
    serve.add_argument("--db", metavar="URL", help="database URL (default: $HCSP_DATABASE_URL, else runs/league.db)")
    serve.add_argument(
        "--create",
        action="store_true",
        help="create the database when it does not exist or holds no league, and upgrade an older schema to "
        "this hcsp's (without it, only an existing league database at this hcsp's schema is served, and "
        "without a token it is opened read-only)",
    )
    serve.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST}, loopback only)")
    serve.add_argument("--port", type=cli_args.integer, default=DEFAULT_PORT,
                       help=f"TCP port (default {DEFAULT_PORT}; 0 picks one)")
    serve.add_argument(
        "--artifacts",
        metavar="DIR",
        type=Path,
        action="append",
        help="a directory replay files are served from, repeatable (default: the runs folder, and the folder "
        "of a SQLite database file). A replay lies in its run's artifact folder: one the league recorded "
        "relative (the usual) is looked for from the current directory, then from the database file's "
        "folder (a copied database beside its copied folders plays without this flag), and served from "
        "there; one recorded absolute is served only inside a directory named here",
    )
    serve.add_argument(
        "--max-body-bytes",
        type=cli_args.integer,
        default=DEFAULT_MAX_BODY_BYTES,
        metavar="N",
        help=f"largest request body accepted, in bytes (default {DEFAULT_MAX_BODY_BYTES}; more is a 413)",
    )
    serve.add_argument(
        "--log-level", default="info", choices=LOG_LEVELS,
        help="uvicorn's log level (default info, which logs each request)",
    )
    serve.set_defaults(func=run_serve)

    bench = add(
        "bench", "api", "load the API (one uvicorn worker) from a second process: requests/s and p50/p99 latency"
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object (the default output too)")
    bench.add_argument("--policies", type=cli_args.integer, default=100,
                       help="policies in the seeded population, 2..200 (default 100)")
    bench.add_argument("--results", type=cli_args.integer, default=100_000,
                       help="match results seeded, at most 10,000,000 (default 100000)")
    bench.add_argument("--clients", type=cli_args.integer, default=8,
                       help="concurrent client connections, at most 64 (default 8)")
    bench.add_argument("--seconds", type=cli_args.seconds, default=5.0, help="load duration per route (default 5)")
    bench.set_defaults(func=run_bench)


def check_bind(host: str, port: int) -> None:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise UserError(
                f"--host {host!r} is not an IP address (e.g. 127.0.0.1, or 0.0.0.0 for every interface)"
            ) from None
    if not 0 <= port <= 65535:
        raise UserError(f"--port {port} is outside 0..65535")


def _open(url: str | None, create: bool, read_only: bool):
    """The database ``hcsp api`` serves: created or upgraded only with ``--create``; read-only
    (a SQLite file opened ``mode=ro``, its journal mode left as it is) when no write route is on."""
    from league.store.db import database_url, open_database

    if create:
        return open_database(url)
    shown = database_url(url, create=False)
    hint = f"pass --create to let `hcsp api` create or upgrade it (hcsp api --db {shown} --create)"
    return open_database(url, create=False, upgrade_schema=False, read_only=read_only, create_hint=hint)


def default_roots(url: str) -> list[Path]:
    """The folders replays are served from when --artifacts names none: the runs folder, and the
    folder of a SQLite database file."""
    from league.store.db import sqlite_file
    from league.store.replay_files import RUNS_FOLDER

    database = sqlite_file(url)
    return [Path(RUNS_FOLDER), *([] if database is None else [database.parent])]


def run_serve(args: argparse.Namespace) -> int:
    import uvicorn
    from sqlalchemy.engine import make_url

    from api import access_log
    from api.app import create_app
    from api.browser_safety import allowed_hosts_for
    from api.timeouts import TimedH11Protocol
    from league.store.db import database_url, sqlite_file

    check_bind(args.host, args.port)
    if args.max_body_bytes < 1:
        raise UserError(f"--max-body-bytes must be at least 1, got {args.max_body_bytes}")
    token = check_token(os.environ.get(TOKEN_ENV))
    writable = args.create or token is not None
    engine = _open(args.db, args.create, read_only=not writable)
    for root in args.artifacts or []:
        if not root.is_dir():
            raise UserError(f"--artifacts {str(root)!r} is not a directory")
    app = create_app(
        engine,
        token=token or "",
        artifact_roots=args.artifacts or default_roots(database_url(args.db, create=False)),
        max_body_bytes=args.max_body_bytes,
        allowed_hosts=allowed_hosts_for(args.host),
        database_dir=None if (database := sqlite_file(database_url(args.db, create=False))) is None
        else database.resolve().parent,
    )
    writes = "enabled" if app.state.token else "disabled (set HCSP_API_TOKEN to enable them)"
    shown = make_url(database_url(args.db, create=False)).render_as_string(hide_password=True)
    opened = " read-only" if not writable else ""
    print(f"hcsp api: serving {shown}{opened}; write routes {writes}", flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, http=TimedH11Protocol,
                log_config=access_log.log_config())
    return 0


def run_bench(args: argparse.Namespace) -> int:
    from api.bench import MAX_CLIENTS, MAX_RESULTS, bench_api
    from api.schemas import MAX_MATRIX_POLICIES

    for name, most in (("results", MAX_RESULTS), ("clients", MAX_CLIENTS)):
        if not 1 <= getattr(args, name) <= most:
            raise UserError(f"--{name} must be in 1..{most:,}, got {getattr(args, name)}")
    if not 2 <= args.policies <= MAX_MATRIX_POLICIES:
        raise UserError(f"--policies must be in 2..{MAX_MATRIX_POLICIES} (a matrix needs pairs, and shows at most "
                        f"{MAX_MATRIX_POLICIES}), got {args.policies}")
    report = bench_api(policies=args.policies, results=args.results, clients=args.clients, seconds=args.seconds)
    print(json.dumps(report, indent=2))
    return 0
