"""A real distributed run (``launch/run_swarm.py``), watched from outside: its metrics.csv and agent CSVs, the
per-step trace stamps (``bench.probe``), RSS / CPU of its processes from /proc, and optionally py-spy profiles."""
from __future__ import annotations

import csv
import json
import shutil
import time
from pathlib import Path

import numpy as np

from bench import profile
from bench.common import ROOT, child_env, proc_cpu, proc_mem, thread_cpu
from bench.probe import step_split
from launch import spawn
from swarm_transport import trace
from launch.common import med, stats

now = time.monotonic


def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _count_rows(path: Path) -> int:
    try:
        with open(path, "rb") as fh:
            return max(0, fh.read().count(b"\n") - 1)
    except OSError:
        return 0


def _alive(pid: int) -> bool:
    """Running (a zombie waiting to be reaped has exited)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _f(row: dict, key: str) -> float:
    try:
        return float(row[key])
    except (KeyError, TypeError, ValueError):
        return float("nan")


def run(n: int, *, task: str, episodes: int, first_train: int, out: Path, seed: int = 0, probe: bool = False,
        profile_s: float = 0.0, profile_from: int | None = None, extra: list[str] | None = None,
        timeout_s: float = 600.0, log=print) -> dict:
    """Run a swarm of N agents for ``episodes`` episodes and measure it. ``first_train`` is the first episode
    with a gradient step (the buffer holds a batch from then on)."""
    profile_from = first_train + 1 if profile_from is None else profile_from
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    env = child_env()
    if probe:
        env[trace.ENV] = str(out / "probe")     # the explicit trace hooks of the env server and agents
    cmd = spawn.module_command("launch.run_swarm", "--agents", str(n), "--task", task, "--episodes", str(episodes),
                               "--out", str(out), "--seed", str(seed), "--quiet", *(extra or []))
    metrics = out / "metrics.csv"
    launched = now()
    logf = open(out / "launcher.log", "w")
    proc = spawn.start(cmd, log=logf, env=env, cwd=ROOT)
    mem_samples: list[dict] = []      # {"t", "rows", "mem": {name: {...}}}
    cpu_marks: dict[str, dict] = {}
    # CPU marks: o0-o1 the learning-off episodes (step loop), a-b the training episodes
    mark_rows = {"o0": 1, "o1": max(2, min(first_train, episodes) - 1)}
    if first_train + 3 < episodes:
        mark_rows.update(a=first_train + 2, b=episodes - 1)
    spies: list[tuple[str, spawn.Popen, Path]] = []
    first_row_t = done_t = None
    exited: dict[str, float] = {}
    last_mem = 0.0
    pids: dict[str, int] = {}
    try:
        while proc.poll() is None:
            if now() - launched > timeout_s:
                proc.terminate()
                raise RuntimeError(f"N={n}: the run took longer than {timeout_s:.0f} s")
            if not pids or len(pids) < n + 2:
                try:
                    pids = json.loads((out / "pids.json").read_text())
                except (OSError, ValueError):
                    pass
            rows = _count_rows(metrics)
            if rows >= 1 and first_row_t is None:
                first_row_t = now()
            if rows >= episodes and done_t is None:
                done_t = now()
            if done_t is not None:
                for name, pid in pids.items():
                    if name not in exited and not _alive(pid):
                        exited[name] = now() - done_t
            if pids and now() - last_mem >= 0.5:
                last_mem = now()
                mem_samples.append({"t": now() - launched, "rows": rows,
                                    "mem": {k: proc_mem(p) for k, p in pids.items()}})
            for mark, at in mark_rows.items():
                if mark not in cpu_marks and rows >= at and pids:
                    cpu_marks[mark] = {"t": now(), "rows": rows, "cpu": {k: proc_cpu(p) for k, p in pids.items()},
                                       "threads": {k: thread_cpu(p) for k, p in pids.items()}}
            if profile_s and not spies and rows >= profile_from and pids and profile.available():
                targets = ["env_server", "agent_0", f"agent_{n // 2}"]
                for name in targets:
                    if name in pids:
                        path = out / f"pyspy_{name}.txt"
                        spies.append((name, profile.start(pids[name], path, profile_s), path))
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        logf.close()
        for _, sp, _ in spies:
            try:
                sp.wait(timeout=profile_s + 30)
            except spawn.TimeoutExpired:
                sp.kill()
    wall = now() - launched
    launcher_log = (out / "launcher.log").read_text()
    if proc.returncode != 0 and _count_rows(metrics) < episodes:
        raise RuntimeError(f"run_swarm N={n} exited {proc.returncode}: " + launcher_log[-2000:])
    result = analyse(out, n, first_train, episodes)
    result["wall_s"] = wall
    result["launcher_status"] = proc.returncode
    if proc.returncode != 0:
        # every episode is in metrics.csv; the launcher stopped children that had not exited within its grace
        result["launcher_note"] = [line.strip() for line in launcher_log.splitlines() if "exited with" in line][:4]
    result["exit_after_last_episode_s"] = {
        "agents_median": med([v for k, v in exited.items() if k.startswith("agent_")]),
        "agents_max": max([v for k, v in exited.items() if k.startswith("agent_")], default=float("nan")),
        "not_seen_exiting": sorted(set(pids) - set(exited))}
    result["startup_s"] = (first_row_t - launched - result["episode_s_first"]) if first_row_t else float("nan")
    result["memory"] = memory(mem_samples, n, first_train)
    result["cpu"] = cpu(cpu_marks, n, "a", "b")
    result["cpu_learning_off"] = cpu(cpu_marks, n, "o0", "o1")
    if spies:
        result["profile"] = {name: profile.summarize(path, profile.ENV_PHASES if name == "env_server"
                                                     else profile.AGENT_PHASES) for name, _, path in spies}
        result["profile"]["duration_s"] = profile_s
    if probe:
        result["step_split"] = step_split(out / "probe", n)
    return result


def analyse(out: Path, n: int, first_train: int, episodes: int) -> dict:
    m = _rows(out / "metrics.csv")
    if len(m) < episodes:
        raise RuntimeError(f"N={n}: metrics.csv has {len(m)} of {episodes} episodes")
    steps = [_f(r, "steps") for r in m]
    play = [_f(r, "play_s") for r in m]
    ep_s = [_f(r, "episode_s") for r in m]
    off = range(1, min(first_train, episodes))          # no learning yet; episode 0 warms up
    # the first update warms autograd up; a run that never trains has no training episodes
    train = range(min(first_train + 2, episodes - 1), episodes) if first_train < episodes else range(0)
    agents = {i: _rows(out / f"agent_{i}.csv") for i in range(n)}

    def agent_col(col: str, eps) -> list[float]:
        eps = set(eps)
        return [_f(r, col) for rows in agents.values() for r in rows if int(r["episode"]) in eps]
    sent = {}
    for rows in agents.values():
        for r in rows:
            sent[int(r["episode"])] = sent.get(int(r["episode"]), 0) + len([x for x in r.get("sent_to", "").split(";") if x])
    missing = sum(_f(r, "missing_actions") for r in m)
    neigh_missing = sum(_f(r, "neighbours_missing") for r in m if r.get("neighbours_missing") not in ("", None))
    return {
        "n": n, "episodes": episodes, "first_train_episode": first_train,
        "episodes_learning_off": len(off), "episodes_training": len(train),
        "episode_s_first": ep_s[0],
        "play_step_s_learning_off": sum(play[e] for e in off) / max(sum(steps[e] for e in off), 1),
        "play_step_s_training": sum(play[e] for e in train) / max(sum(steps[e] for e in train), 1),
        "play_s_learning_off": stats([play[e] for e in off]),
        "iteration_s": stats([ep_s[e] for e in train]),
        "iteration_s_learning_off": stats([ep_s[e] for e in off]),
        "play_s_training": stats([play[e] for e in train]),
        "agent_train_s": stats(agent_col("train_s", train)),
        "agent_round_s": stats(agent_col("round_s", train)),
        "agent_round_s_learning_off": stats(agent_col("round_s", off)),
        "agent_act_s": stats(agent_col("act_s", train)),
        # the agents' own CPU clocks (process_time, every thread) around the play phase, per step
        "agent_cpu_play_per_step_s_learning_off": (sum(agent_col("cpu_play_s", off)) / max(
            sum(steps[e] for e in off) * n, 1)) if agents[0] and "cpu_play_s" in agents[0][0] else float("nan"),
        "params_messages_per_round": med([sent.get(e, 0) for e in train]),
        "missing_actions": missing, "neighbours_missing": neigh_missing,
        "steps_per_episode": med(steps),
    }


def memory(samples: list[dict], n: int, first_train: int) -> dict:
    """RSS of every agent while idle between episodes before any training (buffers built, first episodes
    played), and at the last sample (training), with the peak (VmHWM), PSS and private bytes."""
    idle = next((s for s in samples if 1 <= s["rows"] < first_train and
                 all(s["mem"].get(f"agent_{i}") for i in range(n))), None)
    last = next((s for s in reversed(samples) if all(s["mem"].get(f"agent_{i}") for i in range(n))), None)

    def agg(sample, key):
        if not sample:
            return {}
        return stats([sample["mem"][f"agent_{i}"].get(key, float("nan")) for i in range(n)])
    out = {"idle_rss_mb": agg(idle, "VmRSS"), "idle_pss_mb": agg(idle, "Pss"),
           "idle_private_mb": agg(idle, "Private"), "training_rss_mb": agg(last, "VmRSS"),
           "training_pss_mb": agg(last, "Pss"), "peak_rss_mb": agg(last, "VmHWM"),
           "idle_at_rows": idle["rows"] if idle else None, "last_at_rows": last["rows"] if last else None}
    for name in ("env_server", "topology"):
        seen = [s["mem"][name]["VmRSS"] for s in samples if s["mem"].get(name)]
        if seen:
            out[f"{name}_rss_mb"] = max(seen)
    if last:
        out["total_rss_mb"] = sum(v.get("VmRSS", 0) for v in last["mem"].values() if v)
        out["total_pss_mb"] = sum(v.get("Pss", 0) for v in last["mem"].values() if v)
    return out


def cpu(marks: dict, n: int, start: str, end: str) -> dict:
    """CPU seconds per episode of each role over a window of episodes, and per agent thread (the Python main
    thread vs Zenoh's runtime threads)."""
    if start not in marks or end not in marks or marks[end]["rows"] <= marks[start]["rows"]:
        return {}
    a, b = marks[start], marks[end]
    eps = b["rows"] - a["rows"]
    per = {k: (b["cpu"][k] - a["cpu"][k]) / eps for k in b["cpu"] if a["cpu"].get(k) is not None
           and b["cpu"].get(k) is not None}
    agents = [per[f"agent_{i}"] for i in range(n) if f"agent_{i}" in per]
    threads: dict[str, float] = {}
    for k in b["threads"]:
        if not k.startswith("agent_"):
            continue
        for t, v in b["threads"][k].items():
            threads[t] = threads.get(t, 0.0) + (v - a["threads"].get(k, {}).get(t, 0.0)) / eps / max(len(agents), 1)
    wall = (b["t"] - a["t"]) / eps
    total = sum(per.values())
    return {"window_episodes": eps, "wall_per_episode_s": wall, "cpu_per_episode_s_total": total,
            "cpu_per_episode_s_agent_mean": float(np.mean(agents)) if agents else float("nan"),
            "cpu_per_episode_s_env": per.get("env_server"), "cpu_per_episode_s_topology": per.get("topology"),
            "cpu_busy_cores": total / wall if wall else float("nan"),
            "agent_thread_cpu_per_episode_s": dict(sorted(threads.items(), key=lambda kv: -kv[1])[:8])}
