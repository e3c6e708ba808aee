"""One progress logger for every training loop: the progress line, TensorBoard and JSON lines.

`ProgressLog(folder, ...)` owns, for one training: a tqdm bar on a terminal (off one, a JSON line
through `log` every `every` records instead), TensorBoard scalars under FOLDER/tb (or `tb`), and
FOLDER/progress.jsonl, one line per record. Skills (`hcsp train skill`), high levels (`hcsp train
high-level`), refinements (Stage III) and the league's best responses all record through it.
"""

from __future__ import annotations

import json
import sys
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from tqdm import tqdm


class ProgressLog:
    def __init__(self, folder: str | Path | None, name: str, total: int, done: int = 0, unit: str = "step",
                 postfix: Iterable[str] = (), every: int = 5, log: Callable[[str], Any] | None = print,
                 tb: str | Path | None = None, jsonl: bool = True, bar: bool = True) -> None:
        """`name` prefixes the TensorBoard tags and labels the lines; `postfix` names the keys
        shown on the bar (and in the JSON lines); `done` is where a resumed training stands."""
        from torch.utils.tensorboard import SummaryWriter

        self.name, self.total, self.postfix, self.every, self.log = name, total, tuple(postfix), every, log
        self.folder = None if folder is None else Path(folder)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        tb_dir = tb if tb is not None else (None if self.folder is None else self.folder / "tb")
        self.writer = None if tb_dir is None else SummaryWriter(str(tb_dir))
        self.history = self.folder / "progress.jsonl" if self.folder is not None and jsonl else None
        self.bar = tqdm(total=total, initial=min(done, total), unit=unit, unit_scale=unit == "step",
                        dynamic_ncols=True, disable=not (bar and sys.stderr.isatty()), desc=name)
        self.records = 0

    def record(self, summary: dict[str, Any], step: int, advance: int = 0, line: dict[str, Any] | None = None) -> None:
        """One update's figures at `step` (the TensorBoard x axis): scalars to TensorBoard, the
        record to progress.jsonl, the bar advanced by `advance`; off a terminal, every `every`
        records, `line` (default: the postfix keys) as a JSON line through `log`."""
        self.records += 1
        if self.writer is not None:
            for key, value in summary.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and value is not None:
                    self.writer.add_scalar(f"{self.name}/{key}", value, step)
            self.writer.flush() if self.records % self.every == 0 else None
        if self.history is not None:
            with self.history.open("a") as f:
                f.write(json.dumps({k: round(v, 5) if isinstance(v, float) else v for k, v in summary.items()}) + "\n")
        self.bar.update(advance)
        shown = {k: summary[k] for k in self.postfix if summary.get(k) is not None}
        self.bar.set_postfix({k: f"{v:.3f}" if isinstance(v, float) else v for k, v in shown.items()})
        if self.bar.disable and self.log is not None and self.records % self.every == 0:
            rounded = {k: round(v, 4) if isinstance(v, float) else v for k, v in (line or shown).items()}
            self.log(json.dumps({"training": self.name, "step": step, "of": self.total, **rounded}))

    def close(self) -> None:
        self.bar.close()
        if self.writer is not None:
            self.writer.close()


def pace(samples: list[tuple[float, float]], done: float, total: float | None) -> dict[str, float | None]:
    """From ``samples`` of (seconds, steps) in time order (the last of them now), the steps per
    second between the first and the last, and with a ``total`` the seconds left at that rate."""
    rate = None
    if len(samples) > 1 and samples[-1][0] > samples[0][0]:
        rate = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
    eta = None if not rate or total is None else max(total - done, 0.0) / rate
    return {"steps_per_s": rate, "eta_s": eta}


def logged_pace(folder: str | Path, total_steps: int | None = None, window: int = 10) -> dict[str, Any] | None:
    """A training's pace from FOLDER/progress.jsonl (what `ProgressLog` wrote): its environment
    steps so far, and over its last ``window`` records its steps per second (by their wall time)
    and, given ``total_steps``, the seconds left. None before its first record."""
    history = Path(folder) / "progress.jsonl"
    try:
        with history.open() as f:
            lines = deque(f, maxlen=window + 1)
    except OSError:  # not there yet
        return None
    records = []
    for line in lines:
        try:
            records.append(json.loads(line))
        except ValueError:  # a line being written
            continue
    records = [r for r in records if isinstance(r, dict) and "steps" in r and "wall_time_s" in r][-window:]
    if not records:
        return None
    steps = int(records[-1]["steps"])
    return {"steps": steps, **pace([(r["wall_time_s"], r["steps"]) for r in records], steps, total_steps)}
