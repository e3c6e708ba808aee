"""A catalogue of bad command-line inputs, at least one of each kind a user meets: each is an error
of exit code 2 that names the value (argparse's two lines for a bad argument, one line
`hcsp: error: ...` otherwise), never a traceback."""

from __future__ import annotations

import argparse
import io
import zipfile

import pytest
import torch

from league.cli import build_parser, main
from league.store.db import open_database
from tests.api.seed import record_point

BIG = str(2**70)
LONG_NAME = "a" * 300  # past the 255 bytes a file name may have
UNMAKEABLE = "/proc/nope"  # a folder the kernel refuses to make, to root too (whom os.access lets write anywhere)


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    """The bad files the catalogue names, in one folder."""
    t = tmp_path_factory.mktemp("bad")
    (t / "corrupt.db").write_bytes(bytes(range(256)) * 20)  # not SQLite
    (t / "nested.json").write_text("[" * 100_000 + "]" * 100_000)
    (t / "binary.json").write_bytes(b"\xff\xfe\x00\x01" * 10)
    (t / "a-folder").mkdir()
    (t / "a-file").write_text("x")
    data, _ = record_point(t / "replays")
    (t / "good.mcap").write_bytes(data)
    (t / "truncated.mcap").write_bytes(data[: len(data) // 3])
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0x10
    (t / "flipped.mcap").write_bytes(bytes(flipped))
    buffer = io.BytesIO()
    torch.save({"a": 1}, buffer)
    with zipfile.ZipFile(io.BytesIO(buffer.getvalue())) as src, zipfile.ZipFile(t / "junk.pt", "w") as out:
        for name in src.namelist():  # a real PyTorch zip whose pickle is junk (a truncated BININT)
            out.writestr(name, b"\x80\x02J\x00" if name.endswith("data.pkl") else src.read(name))
    (t / "envs.toml").write_text("envs = 1000000000\n")
    (t / "partners.toml").write_text('[partners]\nsevre = "checkpoints/skills/serve.pt"\n')
    (t / "games.toml").write_text('[run]\nname = "g"\n[workers]\ngames_per_worker = 1000000000000\n')
    (t / "markup.toml").write_text('name = "<svg onload=alert(1)>"\nkind = "nash_averaging"\n'
                                   '[policies]\nbot = "bot"\nrandom = "random"\n')
    open_database(f"sqlite:///{t / 'league.db'}").dispose()
    open_database(f"sqlite:///{t / 'damaged.db'}").dispose()  # a league database, then a page of it overwritten
    league = (t / "damaged.db").read_bytes()
    (t / "damaged.db").write_bytes(league[:4096] + b"\xff" * 4096 + league[8192:])
    return t


CATALOGUE = [
    # a corrupted SQLite file
    ("show-corrupt-db", ["league", "show", "--db", "sqlite:///{t}/corrupt.db"], "is not a league database"),
    ("report-corrupt-db", ["report", "x", "--out", "{t}/r.md", "--db", "sqlite:///{t}/corrupt.db"],
     "is not a league database"),
    ("export-corrupt-db", ["league", "export", "p", "--out", "{t}/out", "--db", "sqlite:///{t}/corrupt.db"],
     "is not a league database"),
    ("api-corrupt-db", ["api", "--db", "sqlite:///{t}/corrupt.db"], "is not a league database"),
    ("show-damaged-db", ["league", "show", "--db", "sqlite:///{t}/damaged.db"], "is damaged (SQLite's quick check"),
    ("report-damaged-db", ["report", "x", "--out", "{t}/r.md", "--db", "sqlite:///{t}/damaged.db"], "is damaged"),
    # integers out of range
    ("matchup-negative-seed", ["eval", "matchup", "bot", "random", "--seed", "-1"], "must be a seed from 0 to"),
    ("matchup-huge-seed", ["eval", "matchup", "bot", "random", "--seed", BIG], "must be a seed from 0 to"),
    ("train-negative-seed", ["train", "high-level", "--seed", "-1"], "must be a seed from 0 to"),
    ("eval-skill-huge-seed", ["eval", "skill", "serve", "--seed", BIG], "must be a seed from 0 to"),
    ("bench-solvers-seed", ["bench", "solvers", "--seed", "-5"], "must be a seed from 0 to"),
    ("show-huge-run", ["league", "show", "--run", BIG], "must be an id from 1 to"),
    ("matchup-huge-policy-id", ["eval", "matchup", BIG, "random", "--db", "sqlite:///{t}/league.db"],
     "beyond the largest id"),
    ("nash-huge-seeds", ["eval", "nash-averaging", "--policies", "bot", "random", "--seeds", BIG], "must be a count"),
    # output paths that cannot be written
    ("mjcf-into-a-folder", ["sim", "export-mjcf", "{t}/a-folder"], "is a folder; name a file in it"),
    ("report-under-a-file", ["report", "x", "--out", "{t}/a-file/r.md"], "is a file, not a folder"),
    ("replays-into-a-file", ["eval", "matchup", "bot", "random", "--replays", "{t}/a-file"], "is a file, not a folder"),
    # output paths the system refuses where the permission bits allow them (as root): a folder that cannot be
    # made, a full disk, a name too long
    ("plot-unmakeable", ["replay", "plot", "{t}/good.mcap", "--out", f"{UNMAKEABLE}/a.png"],
     f"--out '{UNMAKEABLE}/a.png' cannot be written: No such file or directory"),
    ("mjcf-unmakeable", ["sim", "export-mjcf", f"{UNMAKEABLE}/w.xml"],
     f"path '{UNMAKEABLE}/w.xml' cannot be written: No such file or directory"),
    ("skill-out-unmakeable", ["train", "skill", "serve", "--out", f"{UNMAKEABLE}/x"],
     f"--out '{UNMAKEABLE}/x' cannot be written: No such file or directory"),
    ("replays-unmakeable", ["eval", "matchup", "bot", "random", "--replays", f"{UNMAKEABLE}/r"],
     f"--replays '{UNMAKEABLE}/r' cannot be written: No such file or directory"),
    ("export-unmakeable", ["league", "export", "POP", "--out", f"{UNMAKEABLE}/e", "--db", "sqlite:///{t}/league.db"],
     f"--out '{UNMAKEABLE}/e' cannot be written: No such file or directory"),
    ("report-unmakeable", ["report", "NAME", "--out", f"{UNMAKEABLE}/r.md", "--db", "sqlite:///{t}/league.db"],
     f"'{UNMAKEABLE}/r.md' cannot be written: No such file or directory"),
    ("mjcf-full-disk", ["sim", "export-mjcf", "/dev/full"],
     "path '/dev/full' cannot be written: No space left on device"),
    ("inspect-long-name", ["replay", "inspect", f"{{t}}/{LONG_NAME}.mcap"], "cannot be read: File name too long"),
    ("plot-long-name", ["replay", "plot", "{t}/good.mcap", "--out", f"{{t}}/{LONG_NAME}.png"],
     "cannot be written: File name too long"),
    # a suffix that is not what is written
    ("mjcf-as-png", ["sim", "export-mjcf", "{t}/w.png"], "w.png' must end in one of .xml"),
    # a plot suffix matplotlib cannot write
    ("plot-as-text", ["replay", "plot", "{t}/truncated.mcap", "--out", "{t}/p.txt"], "must end in one of"),
    # corrupt MCAP files
    ("inspect-truncated", ["replay", "inspect", "{t}/truncated.mcap"], "is not a readable hcsp MCAP replay"),
    ("plot-truncated", ["replay", "plot", "{t}/truncated.mcap", "--out", "{t}/p.png"],
     "is not a readable hcsp MCAP replay"),
    # a checkpoint zip whose pickle is junk
    ("junk-pickle", ["eval", "matchup", "{t}/junk.pt", "random", "--episodes", "4"], "is not an hcsp checkpoint"),
    # league solve on what is no matrix
    ("solve-nested", ["league", "solve", "{t}/nested.json"], "nests too deeply"),
    ("solve-folder", ["league", "solve", "{t}/a-folder"], "is a folder"),
    ("solve-binary", ["league", "solve", "{t}/binary.json"], "is not text"),
    # sizes that cannot be allocated
    ("huge-envs", ["train", "skill", "goto", "--envs", "1000000000000"], "must be a number of worlds from 1 to"),
    ("huge-episodes", ["eval", "matchup", "bot", "random", "--episodes", "1000000000000"], "must be a count from 1"),
    ("huge-config-envs", ["train", "skill", "goto", "--config", "{t}/envs.toml", "--out", "{t}/goto"],
     "envs: Input should be less than or equal to 65536"),
    ("huge-games-per-worker", ["league", "run", "{t}/games.toml", "--db", "sqlite:///{t}/games.db"],
     "games_per_worker: Input should be less than or equal to 65536"),
    # counts, threads and durations past what one machine can do
    ("huge-threads", ["train", "high-level", "--threads", "100000"],
     "must be a number of threads from 1 to 256, got 100000"),
    ("huge-matchup-threads", ["eval", "matchup", "bot", "random", "--threads", "1e5"],
     "must be a number of threads from 1 to"),
    ("huge-cpus", ["league", "run", "{t}/games.toml", "--cpus", "100000"], "must be a number of CPUs from 1 to"),
    ("huge-demo-seconds", ["demo", "--seconds", "1e12"],
     "must be a simulated time in seconds above 0 and at most 600, got 1e12"),
    ("huge-bench-seconds", ["bench", "sim", "--seconds", "1e12"],
     "must be a duration in seconds above 0 and at most 3,600, got 1e12"),
    ("huge-hierarchy-seconds", ["bench", "hierarchy", "--seconds", "inf"], "must be a duration in seconds"),
    ("huge-steps", ["train", "skill", "serve", "--steps", "1e30"],
     "must be a number of environment steps from 1 to 100,000,000,000, got 1e30"),
    ("huge-solver-size", ["bench", "solvers", "--sizes", "10,1000000"], "must be a matrix size from 1 to 2,000"),
    ("api-bench-no-seconds", ["bench", "api", "--seconds", "0"],
     "must be a duration in seconds above 0 and at most 3,600, got 0"),
    ("huge-api-clients", ["bench", "api", "--clients", "1e5"], "--clients must be in 1..64, got 100000"),
    # a number that is not an integer, where the help writes integers as 2e6
    ("steps-not-an-integer", ["train", "high-level", "--steps", "4.5"],
     "must be an integer (e.g. 4000000, 4_000_000 or 4e6), got '4.5'"),
    # a run name outside the config's rule, wherever a command takes one
    ("nash-name-markup", ["eval", "nash-averaging", "--policies", "bot", "random", "--name", "<svg onload=alert(1)>"],
     "must be a run name (1 to"),
    ("report-name-markup", ["report", "<b>", "--out", "{t}/r.md"], "must be a run name"),
    ("export-run-markup", ["league", "export", "p", "--run", "a b", "--out", "{t}/e"], "must be a run name"),
    ("experiment-name-markup", ["eval", "experiment", "{t}/markup.toml", "--db", "sqlite:///{t}/markup.db"],
     "name: String should match pattern"),
    # a SQLite URL with a host part, which would be dropped
    ("db-url-with-host", ["league", "show", "--db", "sqlite://relative/x.db"],
     "sqlite:///relative.db (from the current folder) or sqlite:////absolute.db"),
    # an unknown skill among the partners
    ("unknown-partner", ["train", "skill", "set", "--config", "{t}/partners.toml", "--out", "{t}/set"],
     "unknown skill 'sevre'"),
]


@pytest.mark.parametrize("argv, message", [c[1:] for c in CATALOGUE], ids=[c[0] for c in CATALOGUE])
def test_a_bad_input_is_an_error_naming_it_never_a_traceback(bad, capsys, argv, message):
    try:
        code = main([a.format(t=bad) for a in argv])
    except SystemExit as exc:  # argparse refuses a bad argument with its usage line and the error
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err and code == 2, err[-1000:]
    lines = err.strip().splitlines()
    assert message in lines[-1], err[-1000:]
    assert len(lines) == 1 or (lines[0].startswith("usage: ") and "error: argument" in lines[-1]), err[-1000:]


@pytest.mark.parametrize("text", ["4e6", "4000000", "4_000_000", "4E6", "4.0e6"])
def test_an_integer_is_read_as_the_help_writes_it(text):
    args = build_parser().parse_args(["train", "high-level", "--steps", text])
    assert args.steps == 4_000_000 and isinstance(args.steps, int)


BOUNDED = {"threads", "cpus", "processes", "seconds", "steps", "rollout_steps", "episodes", "seeds", "games", "batch",
           "envs", "updates", "rounds", "bank_size", "repeats", "sizes"}


def _options(parser, path=()):
    for action in parser._actions:
        if action.choices and isinstance(action.choices, dict):  # subcommands
            for name, sub in action.choices.items():
                yield from _options(sub, (*path, name))
        elif action.dest in BOUNDED:
            yield " ".join(path), action


def test_every_count_thread_and_duration_option_has_an_upper_bound():
    found = list(_options(build_parser()))
    assert len(found) > 40
    for command, action in found:
        if command == "bench api":  # bounded by the command before anything starts: huge-api-clients
            continue
        with pytest.raises(argparse.ArgumentTypeError, match="1e15"):
            action.type("1e15")
