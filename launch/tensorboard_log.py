"""TensorBoard event files mirroring a run's CSV files, when the ``tensorboard`` package is installed.

The CSV files stay the record; the event files are a view of them for people who like TensorBoard.
``launch/run_swarm.py`` keeps the mirror up to date while it runs, so ``tensorboard --logdir
RUN_DIR/tensorboard`` shows a run as it trains: a background thread appends, every few seconds, the CSV rows
written since its last look (importing TensorBoard and writing events never delay the launcher's supervision
or its fault injection).
The agents and the env server never import TensorBoard: only the launcher does.

    RUN_DIR/tensorboard/swarm/      every numeric column of metrics.csv (team return and cost, λ and α per
                                    agent, losses, disagreement, timings), step = episode
    RUN_DIR/tensorboard/agent_<i>/  every numeric column of agent_<i>.csv (λ, α, losses, entropy, counters)
    RUN_DIR/tensorboard/central/    central.csv of MASAC / MASAC-Lag

The same tag in different folders (``lambda`` in ``agent_0`` and ``agent_1``) is drawn as one chart with a
line per agent. Each mirror is rebuilt from the CSVs when it starts (a resumed run rewrites it), so the event
files never hold an episode twice. Without tensorboard installed the mirror does nothing and says so once.

    python -m launch.tensorboard_log RUN_DIR [RUN_DIR ...]     # (re)write the event files of finished runs
"""
from __future__ import annotations

import argparse
import importlib.util
import logging
import math
import shutil
import sys
import threading
from pathlib import Path

log = logging.getLogger("tensorboard_log")

SOURCES = ("metrics.csv", "agent_*.csv", "central.csv")


def available() -> bool:
    return importlib.util.find_spec("tensorboard") is not None


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


class _Tail:
    """The complete lines appended to one CSV file since the last read (a line still being written waits)."""

    def __init__(self, path: Path):
        self.path, self.offset, self.header = path, 0, None
        self.rest = b""

    def rows(self) -> list[dict[str, str]]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return []
        self.offset += len(data)
        data = self.rest + data
        *lines, self.rest = data.split(b"\n")
        out = []
        for raw in lines:
            cells = raw.decode("utf-8", "replace").rstrip("\r").split(",")
            if self.header is None:
                self.header = cells
            elif len(cells) == len(self.header):
                out.append(dict(zip(self.header, cells)))
        return out


class TensorBoardMirror:
    """Appends a run folder's new CSV rows to its event files on every ``poll()`` (or every ``every_s`` on a
    background thread after ``start()``); ``close()`` at the end writes the last rows."""

    def __init__(self, run_dir: Path, *, enabled: bool | None = None):
        self.run_dir = Path(run_dir)
        self.root = self.run_dir / "tensorboard"
        self.enabled = available() if enabled is None else enabled
        self.tails: dict[str, _Tail] = {}
        self.writers: dict[str, object] = {}
        self.scalars = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.enabled:
            shutil.rmtree(self.root, ignore_errors=True)     # a mirror of the CSVs, rebuilt from them

    def _writer(self, name: str):
        if name not in self.writers:
            from torch.utils.tensorboard import SummaryWriter
            self.writers[name] = SummaryWriter(log_dir=str(self.root / name), flush_secs=10)
        return self.writers[name]

    def poll(self) -> int:
        """Mirror every complete row written since the last call; the number of scalars written."""
        if not self.enabled:
            return 0
        for pattern in SOURCES:
            for path in sorted(self.run_dir.glob(pattern)):
                self.tails.setdefault(path.name, _Tail(path))
        written = 0
        for file_name, tail in self.tails.items():
            rows = tail.rows()
            if not rows:
                continue
            from tensorboard.compat.proto.summary_pb2 import Summary
            writer = self._writer("swarm" if file_name == "metrics.csv" else file_name.removesuffix(".csv"))
            events = writer._get_file_writer()
            for row in rows:
                step = _number(row.get("episode", ""))
                if step is None:
                    continue
                # one event per row holding every column (add_scalar makes one event per value, ~150 µs each: at
                # N = 10 that was ~0.1 s of CPU per episode, taken from the swarm on the same two cores)
                values = [Summary.Value(tag=column, simple_value=value) for column, value in
                          ((c, _number(t)) for c, t in row.items() if c != "episode") if value is not None]
                if values:
                    events.add_summary(Summary(value=values), int(step))
                    written += len(values)
        self.scalars += written
        return written

    def start(self, every_s: float = 5.0) -> None:
        """Poll on a daemon thread every ``every_s`` seconds until ``close()``."""
        if not self.enabled or self._thread is not None:
            return

        def loop() -> None:
            while not self._stop.wait(every_s):
                try:
                    self.poll()
                except Exception as exc:  # a view of the CSVs must never take the launcher down
                    log.warning("tensorboard mirror stopped: %s", exc)
                    return

        self._thread = threading.Thread(target=loop, name="tensorboard-mirror", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self.enabled:
            self.poll()
        for writer in self.writers.values():
            writer.close()
        self.writers.clear()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tensorboard_log", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    args = parser.parse_args(argv)
    if not available():
        print("tensorboard_log: the tensorboard package is not installed (pip install tensorboard)", file=sys.stderr)
        return 2
    status = 0
    for run_dir in args.run_dirs:
        if not (run_dir / "metrics.csv").is_file() and not any(run_dir.glob("agent_*.csv")):
            print(f"tensorboard_log: {run_dir}: no metrics.csv or agent_*.csv there", file=sys.stderr)
            status = 2
            continue
        mirror = TensorBoardMirror(run_dir, enabled=True)
        mirror.close()
        print(f"{run_dir / 'tensorboard'}: {mirror.scalars} scalars from {len(mirror.tails)} CSV files")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
