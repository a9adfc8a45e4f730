"""The per-step critical path of a real run, from the trace files its env server and agents write when
started with ``DPDAC_TRACE=<folder>`` (``swarm_transport/trace.py``: explicit hooks in the system's code, off
unless that variable is set; ``bench.swarm_runs.run(probe=True)`` sets it).

Each step cycle (obs t published -> obs t+1 published) is split along the agent whose action the env server
accepted last: the obs on its way to that agent (publication end -> the agent's main thread accepted it), the
agent before acting, its actor, its encode + put of the action, the action on its way back (-> the env
server's main thread accepted it), the rest of the env server's gather, what it does before env.step, env.step,
and the publication of the next step. Times are CLOCK_MONOTONIC, shared by every process of the machine.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from launch.common import med

PARTS = ("obs_to_agent", "agent_before_act", "act", "encode_put_action", "action_to_env", "env_gather_rest",
         "env_pre_step", "env_step", "publish")
LABELS = ("obs to agent", "agent before act", "act", "encode+put", "action to env", "env gather rest",
          "env before step", "env.step", "publish")


def read_traces(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))] if folder.exists() else []


def step_split(folder: Path, n: int) -> dict:
    """The mean of each part over the step cycles every agent took part in (episode 0, the warm-up, left out);
    ``available`` False when the trace files are missing or hold no complete cycle."""
    files = read_traces(folder)
    env = next((f for f in files if f["role"] == "env_server"), None)
    agents = {int(f["role"].split("_")[1]): f for f in files if f["role"].startswith("agent_")}
    if env is None or len(agents) < n:
        return {"available": False, "files": len(files)}
    P = {(e, t): (p0, p1) for e, t, _, p0, p1 in env["put_step"]}
    G = {(e, t): (g0, g1) for e, t, g0, g1 in env["gather"]}
    E = {(e, t): (s0, s1) for e, t, s0, s1 in env["envstep"]}
    A = {(e, t, i): at for e, t, i, at in env["got_action"]}
    S = {(i, e, t): at for i, f in agents.items() for e, t, at in f["got_step"]}
    ACT = {(i, e, t): (a0, a1) for i, f in agents.items() for e, t, a0, a1 in f["act"]}
    PUT = {(i, e, t): (q0, q1) for i, f in agents.items() for e, t, q0, q1 in f["put_action"]}
    parts: dict[str, list[float]] = {k: [] for k in PARTS}
    cycles, spread = [], []
    for (e, t), (g0, g1) in G.items():
        if e < 1 or (e, t) not in P or (e, t + 1) not in P or (e, t) not in E:
            continue
        if not all((i, e, t) in S and (i, e, t) in ACT and (i, e, t) in PUT and (e, t, i) in A for i in range(n)):
            continue
        p1, q = P[(e, t)][1], P[(e, t + 1)][1]
        last = max(range(n), key=lambda i: A[(e, t, i)])
        (a0, a1), (_, u1), s = ACT[(last, e, t)], PUT[(last, e, t)], S[(last, e, t)]
        e0, e1 = E[(e, t)]
        vals = (s - p1, a0 - s, a1 - a0, u1 - a1, A[(e, t, last)] - u1, g1 - A[(e, t, last)], e0 - g1, e1 - e0,
                q - e1)
        for k, v in zip(PARTS, vals):
            parts[k].append(v)
        cycles.append(q - p1)
        arrivals = [S[(i, e, t)] - p1 for i in range(n)]
        spread.append(max(arrivals) - min(arrivals))
    if not cycles:
        return {"available": False, "files": len(files)}
    return {"available": True, "steps": len(cycles), "cycle_s_mean": float(np.mean(cycles)),
            "cycle_s_median": med(cycles), "critical_path_mean_s": {k: float(np.mean(v)) for k, v in parts.items()},
            "obs_spread_s": float(np.mean(spread)),
            "env_put_step_s": med([p1 - p0 for _, _, _, p0, p1 in env["put_step"]]),
            "step_payload_bytes": med([b for _, _, b, _, _ in env["put_step"]])}


def split_rows(figures: dict, ms) -> list[list[str]]:
    """The table of critical paths, one row per N that has one, the times written by ``ms``."""
    rows = [["N", "cycle", *LABELS, "obs spread"]]
    for key, f in figures.items():
        sp = f["step"].get("split") or {}
        if sp.get("available"):
            cp = sp["critical_path_mean_s"]
            rows.append([key, ms(sp["cycle_s_mean"]), *(ms(cp[k]) for k in PARTS), ms(sp["obs_spread_s"])])
    return rows
