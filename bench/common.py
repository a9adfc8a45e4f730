"""Small helpers of the benchmark modules: /proc readings, load, child environments (statistics, ports, the
machine description and JSON writing are in ``launch.common``)."""
from __future__ import annotations

import os
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
PAGE = os.sysconf("SC_PAGE_SIZE")
TICK = os.sysconf("SC_CLK_TCK")


def child_env(**extra: str) -> dict[str, str]:
    """Environment for a child process of the benchmark: the repository importable, one thread."""
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **extra}


def ratio(a: float, b: float) -> float:
    return float(a) / float(b) if b and b == b and a == a else float("nan")


def loadavg() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def wait_quiet(max_load: float, poll_s: float = 30.0, max_wait_s: float = 1200.0, log=print) -> dict:
    """Wait until the 1-minute load average is at most ``max_load`` (polling), at most ``max_wait_s``."""
    start = time.monotonic()
    seen = []
    while True:
        load = loadavg()
        seen.append(load[0] if load else None)
        if not load or load[0] <= max_load:
            return {"waited_s": round(time.monotonic() - start, 1), "load_at_start": load, "quiet": True,
                    "polls": seen}
        if time.monotonic() - start >= max_wait_s:
            log(f"load {load[0]} still above {max_load} after {max_wait_s:.0f} s: running anyway")
            return {"waited_s": round(time.monotonic() - start, 1), "load_at_start": load, "quiet": False,
                    "polls": seen}
        log(f"1-minute load {load[0]} > {max_load}: waiting {poll_s:.0f} s")
        time.sleep(poll_s)


# --- /proc ------------------------------------------------------------------------------------------------
def proc_mem(pid: int) -> dict | None:
    """VmRSS and VmHWM (peak RSS) from /proc/<pid>/status, Pss and private bytes from smaps_rollup, in MB."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM", "VmSize"):
                out[key] = int(rest.split()[0]) / 1024
    except (OSError, ValueError, IndexError):
        return None
    try:
        priv = 0
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            key, _, rest = line.partition(":")
            if key == "Pss":
                out["Pss"] = int(rest.split()[0]) / 1024
            elif key in ("Private_Clean", "Private_Dirty"):
                priv += int(rest.split()[0])
        out["Private"] = priv / 1024
    except (OSError, ValueError, IndexError):
        pass
    return out


def proc_cpu(pid: int) -> float | None:
    """User + system CPU seconds of a process (all its threads)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK
    except (OSError, ValueError, IndexError):
        return None


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name (threads of the same name summed): the Python main thread vs Zenoh's."""
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            text = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        name = text[text.index("(") + 1:text.rindex(")")]
        fields = text.rsplit(")", 1)[1].split()
        name = "main" if tid == str(pid) else "".join(c if not c.isdigit() else "#" for c in name)
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / TICK
    return out


def cpu_snapshot() -> tuple[float, float, float]:
    """(wall, machine busy CPU seconds from /proc/stat, this process's + its waited-for descendants' CPU)."""
    busy = float("nan")
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
        busy = (sum(fields[:8]) - idle) / TICK
    except (OSError, ValueError, IndexError):
        pass
    t = os.times()
    return time.monotonic(), busy, t.user + t.system + t.children_user + t.children_system


def foreign_cores(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """Cores' worth of CPU used by processes outside this benchmark between two snapshots (its own children
    are counted once they have been waited for, as every benchmark child is by the end of a section)."""
    wall = b[0] - a[0]
    return max(0.0, ((b[1] - a[1]) - (b[2] - a[2])) / wall) if wall > 0 else float("nan")


def busy_cores(window_s: float = 3.0) -> float:
    """Cores' worth of CPU the whole machine used over the next ``window_s`` seconds (between benchmark
    sections nothing of the benchmark runs, so this is other processes' load)."""
    a = cpu_snapshot()
    time.sleep(window_s)
    b = cpu_snapshot()
    return (b[1] - a[1]) / (b[0] - a[0])


def wait_idle(max_cores: float, max_wait_s: float, window_s: float = 3.0) -> dict:
    """Wait until the machine's CPU use over a window is at most ``max_cores`` (at most ``max_wait_s``)."""
    start = time.monotonic()
    samples = []
    while True:
        busy = busy_cores(window_s)
        samples.append(round(busy, 2))
        if busy <= max_cores or time.monotonic() - start >= max_wait_s:
            return {"waited_s": round(time.monotonic() - start, 1), "busy_cores": round(busy, 2),
                    "idle": busy <= max_cores, "samples": samples[-10:]}
