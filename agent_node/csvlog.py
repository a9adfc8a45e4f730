"""An agent's per-episode CSV log (RUN_DIR/<name>.csv): one row per iteration, appended, flushed every row.

A restarted or resumed agent appends to its own history under the header it already has.
"""
from __future__ import annotations

import csv
from pathlib import Path

# columns written even before the first gradient step, so every row of a run has them
LOSS_COLUMNS = ("loss_critic_r", "loss_critic_c", "loss_actor", "loss_dual", "qc_mean", "loss_alpha", "entropy")


def read_header(path: Path) -> list[str] | None:
    if not path.exists() or path.stat().st_size == 0:
        return None
    with open(path, newline="") as fh:
        return next(csv.reader(fh), None)


class CsvLog:
    def __init__(self, path: Path):
        header = read_header(path)
        self._fh = open(path, "a", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=header, extrasaction="ignore") if header else None

    def write(self, row: dict) -> None:
        if self._writer is None:
            self._writer = csv.DictWriter(self._fh, fieldnames=list(row) + [k for k in LOSS_COLUMNS if k not in row],
                                          extrasaction="ignore")
            self._writer.writeheader()
        self._writer.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()
