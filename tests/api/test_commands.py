"""`hcsp api` and `hcsp bench api`: bad arguments are clear errors before anything starts, the
server binds loopback by default and answers, it creates or upgrades a database only with
--create, without a token it reads the file without changing a byte, and the bench prints its
figures as JSON."""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import closing, contextmanager
from pathlib import Path

import pytest
from sqlalchemy.exc import OperationalError

from api.auth import TOKEN_ENV
from api.browser_safety import LOOPBACK_HOSTS, allowed_hosts_for
from league.cli import build_parser, main
from league.store.db import head_version, make_engine, open_database, schema_version, upgrade
from tests.api.seed import seed_league

OLDER_REVISION = "0002"


def test_the_default_bind_is_loopback_port_8000():
    args = build_parser().parse_args(["api"])
    assert (args.host, args.port, args.db) == ("127.0.0.1", 8000, None)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["api", "--port", "70000"], "--port 70000 is outside 0..65535"),
        (["api", "--host", "example.com"], "--host 'example.com' is not an IP address"),
        (["api", "--max-body-bytes", "0"], "--max-body-bytes must be at least 1, got 0"),
        (["api", "--db", "mysql://localhost/league"], "unsupported database backend 'mysql'"),
        (["bench", "api", "--policies", "1"], "--policies must be in 2..200"),
        (["bench", "api", "--policies", "100000"], "--policies must be in 2..200"),
        (["bench", "api", "--clients", "0"], "--clients must be in 1..64, got 0"),
        (["bench", "api", "--clients", "5000"], "--clients must be in 1..64, got 5000"),
        (["bench", "api", "--results", str(10**12)], "--results must be in 1..10,000,000"),
    ],
)
def test_bad_arguments_are_errors_naming_the_value(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("bind", "hosts"),
    [
        ("127.0.0.1", LOOPBACK_HOSTS),
        ("127.0.0.2", LOOPBACK_HOSTS),
        ("::1", LOOPBACK_HOSTS),
        ("localhost", LOOPBACK_HOSTS),
        ("0.0.0.0", None),
        ("10.1.2.3", None),
    ],
)
def test_a_loopback_bind_answers_loopback_host_names_only(bind, hosts):
    assert allowed_hosts_for(bind) == hosts


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextmanager
def _hcsp_api(*argv: str) -> Iterator[tuple[str, subprocess.Popen]]:
    """`hcsp api ARGV` without a token, on a free port: yields its base URL once /health answers."""
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != TOKEN_ENV}
    server = subprocess.Popen(
        [sys.executable, "-m", "league.cli", "api", *argv, "--port", str(port)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"{url}/health", timeout=1).close()
                break
            except OSError:
                assert server.poll() is None and time.monotonic() < deadline, "hcsp api did not come up"
                time.sleep(0.2)
        yield url, server
    finally:
        server.terminate()
        server.communicate(timeout=30)


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=30) as response:
        return response.read()


def test_hcsp_api_serves_the_database(tmp_path):
    with _hcsp_api("--db", f"sqlite:///{tmp_path / 'league.db'}", "--create") as (url, server):
        health = json.loads(_get(f"{url}/health"))
        assert health["status"] == "ok" and health["schema_version"] == health["schema_head"]
        rebound = urllib.request.Request(f"{url}/health", headers={"Host": "rebound.example"})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(rebound, timeout=10)
        assert refused.value.code == 400
        with pytest.raises(urllib.error.HTTPError):  # a token in the URL is never read, nor logged
            urllib.request.urlopen(f"{url}/runs/1?token=s3cret-in-the-url&x=1", timeout=10)
        server.terminate()
        output, _ = server.communicate(timeout=30)
    assert "write routes disabled (set HCSP_API_TOKEN to enable them)" in output
    assert "GET /runs/1?token=***&x=1 HTTP/1.1" in output and "s3cret" not in output, output


@pytest.mark.parametrize("present", ["missing", "empty"])
def test_hcsp_api_creates_no_database_unless_told_to(capsys, tmp_path, present):
    path = tmp_path / "league.db"
    if present == "empty":
        path.touch()
    url = f"sqlite:///{path}"
    assert main(["api", "--db", url]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"--db {url} --create" in err and ("does not exist" if present == "missing" else "holds no league") in err
    assert (path.exists(), path.stat().st_size if path.exists() else None) == (
        (False, None) if present == "missing" else (True, 0)
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if present == "missing" else ["league.db"])


def test_hcsp_api_upgrades_an_older_schema_only_when_told_to(capsys, tmp_path):
    url = f"sqlite:///{tmp_path / 'league.db'}"
    engine = make_engine(url)
    upgrade(engine, OLDER_REVISION)
    assert main(["api", "--db", url]) == 2
    err = capsys.readouterr().err
    assert f"schema revision '{OLDER_REVISION}', older than this hcsp's '{head_version()}'" in err and "--create" in err
    assert schema_version(engine) == OLDER_REVISION
    engine.dispose()


def _rollback_journal_league(path: Path) -> tuple[str, list[int]]:
    """A seeded league in a SQLite file in rollback-journal mode, as the shipped snapshot is."""
    url = f"sqlite:///{path}"
    engine = open_database(url)
    league = seed_league(engine)
    engine.dispose()
    with closing(sqlite3.connect(path)) as conn:
        conn.execute("PRAGMA journal_mode=DELETE")
    return url, [league.stage2, *league.hl]


def test_hcsp_api_without_a_token_reads_the_file_and_changes_nothing(tmp_path):
    path = tmp_path / "shipped" / "results.db"
    path.parent.mkdir()
    url, (stage2, *policies) = _rollback_journal_league(path)
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    matrix = "&".join(f"policy_ids={p}" for p in policies)
    with _hcsp_api("--db", url) as (base, server):
        assert b"hcsp league" in _get(f"{base}/")
        assert json.loads(_get(f"{base}/runs"))["items"][0]["name"] == "hcsp-demo"
        assert json.loads(_get(f"{base}/matrix?{matrix}"))["policy_ids"] == sorted(policies)
        assert _get(f"{base}/populations/{stage2}/matrix.png").startswith(b"\x89PNG")
        server.terminate()
        output, _ = server.communicate(timeout=30)
    assert f"serving {url} read-only" in output
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before  # no WAL switch, no migration
    assert [p.name for p in path.parent.iterdir()] == ["results.db"]  # no journal left beside it


def test_a_read_only_engine_refuses_to_write(tmp_path):
    url, _ = _rollback_journal_league(tmp_path / "league.db")
    engine = open_database(url, create=False, read_only=True)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "delete"
        with pytest.raises(OperationalError, match="readonly"):
            conn.exec_driver_sql("DELETE FROM runs")
    engine.dispose()


def test_bench_api_prints_figures_per_route(capsys):
    argv = ["bench", "api", "--json", "--policies", "4", "--results", "300", "--clients", "2", "--seconds", "0.3"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["policies"], report["results"], report["workers"]) == (4, 300, 1)
    assert report["results_recorded_under_load"] >= 0
    for name in ("matrix", "policies_list", "matrix_while_recording", "policies_list_while_recording",
                 "health_beside_matrix_while_recording", "health_beside_policies_list_while_recording"):
        figures = report["routes"][name]
        assert figures["requests"] > 0 and figures["errors"] == 0
        assert 0 < figures["p50_ms"] <= figures["p99_ms"] <= figures["max_ms"]
    assert isinstance(report["meets_targets"], bool)


@pytest.mark.parametrize("token, message", [
    ("   ", "is blank or has whitespace around it"),
    (" a-long-enough-token-value ", "is blank or has whitespace around it"),
    ("x", "has 1 characters; a token needs at least 16"),
])
def test_a_token_no_client_could_use_well_is_refused_before_serving(tmp_path, monkeypatch, capsys, token, message):
    from league.cli import main

    monkeypatch.setenv(TOKEN_ENV, token)
    code = main(["api", "--create", "--db", f"sqlite:///{tmp_path / 'league.db'}", "--port", str(_free_port())])
    err = capsys.readouterr().err
    assert code == 2 and message in err and TOKEN_ENV in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "league.db").exists()  # refused before anything was opened
