"""What a run folder holds: how many episodes its metrics.csv has, whether it is new, to resume, done or
someone else's, whether its final checkpoints are there, and its latest return and cost."""
from __future__ import annotations

import csv
import datetime
import json
import os
from pathlib import Path

import numpy as np

from launch.experiment_config import differences
from launch.experiment.grid import Entry


TAIL = 10                # progress: mean return/cost over this many latest episodes


# --- what a run folder holds ------------------------------------------------------------------------------------
def count_episodes(metrics_csv: Path) -> int:
    """Data rows of a metrics.csv (0 if it does not exist)."""
    if not metrics_csv.exists():
        return 0
    with open(metrics_csv, newline="") as fh:
        return max(0, sum(1 for _ in csv.reader(fh)) - 1)


def run_state(entry: Entry) -> tuple[str, str]:
    """What to do with an entry's run folder: ``new`` (start it), ``done`` (skip: all M episodes are in
    metrics.csv), ``resume`` (continue it with run_swarm --resume), or ``conflict`` (it holds another run)."""
    d = entry.run_dir
    metrics = d / "metrics.csv"
    if not metrics.exists():
        return "new", "not started"
    exp = d / "experiment.json"
    if not exp.exists():
        return "conflict", f"{d} holds a run that run_experiment did not start (no experiment.json)"
    try:
        saved = json.loads(exp.read_text())
        diff = [k for k in ("task", "algo", "seed") if saved.get(k) != getattr(entry, k)]
        diff += differences(saved["config"], entry.config)
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        return "conflict", f"{exp} is unreadable: {err}"
    if diff:
        k = diff[0]
        was = saved.get(k, saved.get("config", {}).get(k))
        now = getattr(entry, k, entry.config.get(k))
        return "conflict", (f"{d} was made with {k} = {was!r}, this grid asks for {now!r} "
                            f"(differs in {', '.join(diff)}); choose another --out or remove the folder")
    done = count_episodes(metrics)
    if done >= entry.episodes:
        return "done", f"{done}/{entry.episodes} episodes"
    if not (d / "config.json").exists():
        return "conflict", f"{d} has metrics.csv but no config.json to resume from"
    return "resume", f"{done}/{entry.episodes} episodes"


def final_checkpoints(run_dir: Path, episodes: int) -> bool:
    """Whether every learner named in models/ has a checkpoint written after its last episode."""
    import torch
    models = sorted((run_dir / "models").glob("*.json"))
    if not models:
        return False
    for m in models:
        path = run_dir / "checkpoints" / f"{m.stem}.pt"
        try:
            if int(torch.load(path, weights_only=True).get("next_episode", -1)) < episodes:
                return False
        except Exception:  # noqa: BLE001 - missing or unreadable: not final
            return False
    return True


def tail_rows(metrics_csv: Path, n: int = TAIL) -> list[dict]:
    """The last ``n`` rows of a (possibly long, growing) metrics.csv, reading only its head and tail."""
    try:
        with open(metrics_csv, "rb") as fh:
            header = fh.readline().decode(errors="replace").strip()
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 64 * 1024))
            lines = fh.read().decode(errors="replace").splitlines()
    except FileNotFoundError:
        return []
    if not header:
        return []
    if size > 64 * 1024:
        lines = lines[1:]   # the first line of the window may be cut
    body = [ln for ln in lines if ln and ln != header]
    names = header.split(",")
    return [dict(zip(names, r)) for r in csv.reader(body[-n:]) if len(r) == len(names)]


def latest(metrics_csv: Path) -> tuple[int, float, float] | None:
    """(episodes done, mean team return, mean team cost over the last TAIL episodes), or None."""
    rows = tail_rows(metrics_csv)
    if not rows:
        return None
    try:
        ret = np.mean([float(r["team_return"]) for r in rows])
        cost = np.mean([float(r["team_cost"]) for r in rows])
        return int(rows[-1]["episode"]) + 1, float(ret), float(cost)
    except (KeyError, ValueError, IndexError):
        return None


def fmt_duration(seconds: float) -> str:
    if not np.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}"


def now_text() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")
