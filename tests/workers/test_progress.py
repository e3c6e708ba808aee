"""What a training's progress log says of its pace (`workers.progress`)."""

from __future__ import annotations

import pytest

from workers.progress import ProgressLog


def test_the_pace_of_a_logged_training_is_read_from_its_last_records(tmp_path):
    from workers.progress import logged_pace

    assert logged_pace(tmp_path) is None  # nothing logged yet
    log = ProgressLog(tmp_path, "t", total=100_000, log=None, tb=tmp_path / "tb")
    for k in range(1, 16):  # 1,000 steps per update, an update every 2 s
        log.record({"steps": 1000 * k, "wall_time_s": 2.0 * k}, 1000 * k)
    log.close()
    with (tmp_path / "progress.jsonl").open("a") as f:
        f.write('{"steps": 16000, "wall_')  # a line still being written is left out
    got = logged_pace(tmp_path, total_steps=100_000)
    assert got == {"steps": 15_000, "steps_per_s": pytest.approx(500.0), "eta_s": pytest.approx(170.0)}
    assert logged_pace(tmp_path)["eta_s"] is None  # no total: no time left
