"""Output paths named on the command line are checked before any work: one line naming the path."""

import os
from pathlib import Path

import pytest

from league.cli import main


@pytest.fixture
def files(tmp_path):
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "a-folder").mkdir()
    return tmp_path


@pytest.mark.parametrize("argv, message", [
    (["sim", "export-mjcf", "{t}/a-folder"], "path '{t}/a-folder' is a folder"),
    (["sim", "export-mjcf", "{t}/a-file/world.xml"], "'{t}/a-file' is a file, not a folder"),
    (["replay", "plot", "{t}/a-file", "--out", "{t}/p.txt"], "--out '{t}/p.txt' must end in one of"),
    (["replay", "plot", "{t}/a-file", "--out", "{t}/a-folder"], "--out '{t}/a-folder' is a folder"),
    (["report", "x", "--out", "{t}/a-folder"], "--out '{t}/a-folder' is a folder"),
    (["league", "export", "p", "--out", "{t}/a-file"], "--out '{t}/a-file' is a file, not a folder"),
    (["eval", "matchup", "bot", "random", "--episodes", "4", "--replays", "{t}/a-file"],
     "--replays '{t}/a-file' is a file, not a folder"),
    (["train", "high-level", "--out", "{t}/a-file"], "--out '{t}/a-file' is a file, not a folder"),
    (["train", "skill", "goto", "--out", "{t}/a-file/deeper"], "'{t}/a-file' is a file, not a folder"),
])
def test_an_output_path_that_cannot_be_written_is_one_line_naming_it(files, capsys, argv, message):
    t = str(files)
    code = main([a.format(t=t) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and message.format(t=t) in err and len(err.strip().splitlines()) == 1, err


def test_a_folder_that_is_not_writable_is_named(tmp_path, capsys, monkeypatch):
    """The permission bits stop every user but root, so the check asks os.access, which says what
    this user may do; here it answers as for a user who may not write into the folder."""
    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr("sim.paths.os.access", lambda path, mode: False if Path(path) == locked else real(path, mode))
    assert main(["sim", "export-mjcf", str(locked / "world.xml")]) == 2
    assert f"the folder {str(locked)!r} is not writable" in capsys.readouterr().err
    assert main(["league", "export", "p", "--out", str(locked)]) == 2
    assert f"--out {str(locked)!r} is not writable" in capsys.readouterr().err
