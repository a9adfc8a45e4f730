"""Does the live monitor slow the swarm? Paired runs of the same swarm, monitor off and on, in turns.

    python -m bench --monitor-only --monitor-pairs 3 --agents 10

Each pair is a run without the monitor, then the same run (same seed) with ``run_swarm.py --monitor 0`` and one
page's worth of reader on its event stream (a thread here reads ``/events`` to the end, as an open browser tab
would), so the monitor process does all its work: it hears every Stats put, aggregates, and encodes the stream.
The figure is the median training-iteration time (metrics.csv ``episode_s`` over the training episodes) of each
run; the ratio on/off is compared with the spread between the off runs themselves (the noise of the machine).
"""
from __future__ import annotations

import re
import threading
import time
import urllib.request
from pathlib import Path

from bench import swarm_runs
from bench.common import ratio
from launch.common import stats

URL = re.compile(r"monitor: (http://[0-9.]+:[0-9]+/)")


def _read_events(log: Path, stop: threading.Event, seen: dict) -> None:
    """Wait for the launcher to print the monitor's URL, then read its event stream until the run ends."""
    while not stop.is_set():
        found = URL.search(log.read_text(errors="replace")) if log.exists() else None
        if found:
            break
        time.sleep(0.2)
    else:
        return
    seen["url"] = found.group(1)
    while not stop.is_set():
        try:
            with urllib.request.urlopen(found.group(1) + "events", timeout=5) as resp:
                while not stop.is_set():
                    chunk = resp.read1(65536)
                    if not chunk:
                        break
                    seen["bytes"] = seen.get("bytes", 0) + len(chunk)
        except OSError:
            time.sleep(0.2)   # not serving yet, or the run is over


def watched_run(n: int, *, out: Path, extra: list[str], **kw) -> dict:
    """``swarm_runs.run`` with the monitor on and its event stream read throughout."""
    stop, seen = threading.Event(), {}
    reader = threading.Thread(target=_read_events, args=(out / "launcher.log", stop, seen), daemon=True)
    reader.start()
    try:
        result = swarm_runs.run(n, out=out, extra=[*extra, "--monitor", "0"], **kw)
    finally:
        stop.set()
        reader.join(timeout=10)
    result["monitor_stream_bytes"] = seen.get("bytes", 0)
    if not seen.get("bytes"):
        raise RuntimeError(f"N={n}: the monitor's event stream was never read ({seen})")
    return result


def measure(bench, n: int, pairs: int, episodes: int, first_train: int) -> dict:
    a = bench.args
    common = dict(task=a.task, episodes=episodes, first_train=first_train, seed=a.seed, log=bench.log)
    extra = ["--density", str(a.density)]
    off, on = [], []
    for p in range(pairs):
        res = bench.section(f"N={n} distributed run, monitor off (pair {p + 1} of {pairs})", swarm_runs.run, n,
                            out=bench.work / f"swarm_n{n}_monitor_off_{p}", extra=extra, **common)
        off.append((res or {}).get("iteration_s", {}).get("median", float("nan")))
        res = bench.section(f"N={n} distributed run, monitor on and its stream read (pair {p + 1} of {pairs})",
                            watched_run, n, out=bench.work / f"swarm_n{n}_monitor_on_{p}", extra=extra, **common)
        on.append((res or {}).get("iteration_s", {}).get("median", float("nan")))
        bench.log(f"N={n} pair {p + 1}: iteration {off[-1] * 1e3:.1f} ms off, {on[-1] * 1e3:.1f} ms on")
    s_off, s_on = stats(off), stats(on)
    return {"n": n, "pairs": pairs, "episodes": episodes, "iteration_s_off": off, "iteration_s_on": on,
            "ratio_on_vs_off": ratio(s_on.get("median", float("nan")), s_off.get("median", float("nan"))),
            "pair_ratios": [ratio(b, a_) for a_, b in zip(off, on)],
            "noise_off_max_vs_min": ratio(s_off.get("max", float("nan")), s_off.get("min", float("nan")))}
