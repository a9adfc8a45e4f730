"""Small helpers shared by the launch tools and the benchmark (which builds on launch, never the reverse):
one thread per process, summary statistics, a free TCP port, an atomic JSON write, and the description of the
machine a result was measured on."""
from __future__ import annotations

import json
import os
import platform
import socket
import sys
from importlib import metadata
from pathlib import Path

from swarm_proto.config import write_atomic


def one_thread() -> None:
    """Compute on one thread, as every system process does."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch
    torch.set_num_threads(1)


def stats(values) -> dict:
    """Median, quartiles, mean, min, max and count of a list of numbers (empty: count 0 only)."""
    xs = sorted(float(v) for v in values if v == v)
    if not xs:
        return {"n": 0}

    def q(p: float) -> float:
        k = (len(xs) - 1) * p
        lo, hi = int(k), min(int(k) + 1, len(xs) - 1)
        return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)
    return {"n": len(xs), "median": q(0.5), "p25": q(0.25), "p75": q(0.75), "mean": sum(xs) / len(xs),
            "min": xs[0], "max": xs[-1]}


def med(values) -> float:
    return stats(values).get("median", float("nan"))


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_json(path: Path, obj, *, sort_keys: bool = False) -> None:
    """Write ``obj`` as indented JSON through a temporary file and a rename (a reader never sees half a file);
    numpy values become numbers and lists, anything else unknown its ``str``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(obj, indent=2, sort_keys=sort_keys, default=_default) + "\n"
    write_atomic(path, lambda fh: fh.write(text.encode()))


def _default(obj):
    try:
        import numpy as np
        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:
        pass
    return str(obj)


def python() -> str:
    return sys.executable


# --- the machine --------------------------------------------------------------------------------------------
def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def cpu_model() -> str:
    from launch import spawn
    try:
        for line in spawn.run(["lscpu"], timeout=10).stdout.splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, spawn.SubprocessError):
        pass
    for line in _read_lines("/proc/cpuinfo"):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict:
    """Cores, CPU model, memory and the versions of what the system runs on."""
    mem_kb = 0
    for line in _read_lines("/proc/meminfo"):
        if line.startswith("MemTotal:"):
            mem_kb = int(line.split()[1])
    return {"nproc": os.cpu_count(), "cores_available": cores(), "cpu_model": cpu_model(),
            "memory_gb": round(mem_kb / 2**20, 1), "python": platform.python_version(),
            "torch": version("torch"), "eclipse_zenoh": version("eclipse-zenoh"), "numpy": version("numpy"),
            "msgpack": version("msgpack"), "kernel": platform.release(), "platform": platform.platform()}


def _read_lines(path: str) -> list[str]:
    try:
        return Path(path).read_text().splitlines()
    except OSError:
        return []
