"""Loaded by every Python process started with this folder on PYTHONPATH. Does nothing unless
DPDAC_BENCH_PROBE names a folder (or DPDAC_BENCH_LEVERS lists fixes to try): then ``bench.probe`` timestamps the per-step path of the env server and the
agents (the system's code is not changed: functions are wrapped at import)."""
import os

if os.environ.get("DPDAC_BENCH_PROBE") or os.environ.get("DPDAC_BENCH_LEVERS"):
    try:
        import bench.probe as _probe
        _probe.install(os.environ.get("DPDAC_BENCH_PROBE") or None)
    except Exception as _exc:  # noqa: BLE001 - instrumentation must never stop a process
        import sys
        sys.stderr.write(f"bench probe not installed: {_exc!r}\n")
