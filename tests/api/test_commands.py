"""`hcsp api` and `hcsp bench api`: bad arguments are clear errors before anything starts, the
server binds loopback by default and answers, and the bench prints its figures as JSON."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from api.auth import TOKEN_ENV
from api.browser_safety import LOOPBACK_HOSTS, allowed_hosts_for
from league.cli import build_parser, main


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
        (["bench", "api", "--seconds", "0"], "--seconds must be in (0, 600], got 0.0"),
        (["bench", "api", "--policies", "1"], "--policies must be at least 2"),
        (["bench", "api", "--clients", "0"], "--clients must be at least 1, got 0"),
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


def test_hcsp_api_serves_the_database(tmp_path):
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != TOKEN_ENV}
    server = subprocess.Popen(
        [sys.executable, "-m", "league.cli", "api", "--db", f"sqlite:///{tmp_path / 'league.db'}", "--port", str(port)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=1) as response:
                    health = json.load(response)
                break
            except OSError:
                assert server.poll() is None and time.monotonic() < deadline, "hcsp api did not come up"
                time.sleep(0.2)
        assert health["status"] == "ok" and health["schema_version"] == health["schema_head"]
        rebound = urllib.request.Request(f"http://127.0.0.1:{port}/health", headers={"Host": "rebound.example"})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(rebound, timeout=10)
        assert refused.value.code == 400
    finally:
        server.terminate()
        output, _ = server.communicate(timeout=30)
    assert "write routes disabled (set HCSP_API_TOKEN to enable them)" in output


def test_bench_api_prints_figures_per_route(capsys):
    argv = ["bench", "api", "--json", "--policies", "4", "--results", "300", "--clients", "2", "--seconds", "0.3"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["policies"], report["results"], report["workers"]) == (4, 300, 1)
    assert report["routes"]["matrix_while_recording"]["results_recorded"] >= 0
    for name in ("matrix", "policies_list", "matrix_while_recording"):
        figures = report["routes"][name]
        assert figures["requests"] > 0 and figures["errors"] == 0
        assert 0 < figures["p50_ms"] <= figures["p99_ms"] <= figures["max_ms"]
    assert isinstance(report["meets_targets"], bool)
