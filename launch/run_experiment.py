"""Run a grid of algorithms × tasks × seeds (× swept settings) through run_swarm, then plot and evaluate it.

    python -m launch.run_experiment --tasks formation --algos dpdac-er dac-er --seeds 0 1 \\
        --set M=30 D=25 B=5000 hidden=32 --out runs/small

Each run starts from the task's config (``agent_node/table2.py``: the paper's Table 2, see
``launch/experiment_config.py`` for the key names), with ``--set KEY=VALUE`` applied to every run and
``--sweep KEY=V1,V2,...`` adding one variant per value. Every run is its own run folder

    OUT/<task>/<algo>/seed<k>/            (a swept setting: OUT/<task>/<algo>+<key>=<value>/seed<k>/)

started as ``python -m launch.run_swarm ... --out RUN_DIR`` in a subprocess (its output goes to
RUN_DIR/run_swarm.log), one after another or ``--parallel K`` at a time. Besides what run_swarm writes there
(config.json, metrics.csv, checkpoints/, ...), RUN_DIR/experiment.json holds this grid's entry: task,
algorithm, seed, variant, the resolved config in the paper's names and the exact run_swarm flags.

Resumable: a run whose metrics.csv holds all M episodes is skipped; one with fewer (an interrupted run, or M
raised since) is continued with ``run_swarm --resume``; a folder made with a different config is left alone
and reported. Ctrl-C stops the running runs cleanly (they checkpoint); the same command continues them.

One progress display covers the grid: runs done / total, the episode rate, the ETA, and each running run's
episode and mean return and cost over its last 10 episodes. Each run that finishes is evaluated at once,
beside the next run (``launch/evaluate.py RUN_DIR --episodes K --sampled`` in a subprocess: K deterministic
episodes, the same K with sampled actions, the policies' entropy against H_0; RUN_DIR/evaluation.json, its
output in RUN_DIR/evaluate.log), so a grid stopped early still leaves its finished runs evaluated. At the end
it writes OUT/curves.png (cost and return per task, mean ± std over seeds, the threshold dashed;
``launch/experiment_plots.py``), evaluates every finished run that has no up-to-date evaluation yet (one
finished by an earlier grid, say) and writes OUT/evaluation_summary.json and OUT/evaluation_summary.md. The
summary keeps the rows of earlier grids in the same OUT (runs this command did not list, e.g. other seeds)
whose evaluation.json is still there, so a grid run in pieces ends with one summary of all its runs.
"""
from __future__ import annotations

import argparse
import csv
import datetime
import itertools
import json
import os
import signal
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

from agent_node.algorithms import algo as algo_spec
from launch.experiment_config import (TASKS, ConfigError, config_source, differences,
                                      load_config, parse_overrides, to_flags)
from launch import spawn
from launch.common import write_json
from launch.experiment_plots import variant_label

LAUNCHER = "launch.run_swarm"    # started as python -m ...
EVALUATOR = "launch.evaluate"
STOP_GRACE_S = 40.0      # run_swarm needs up to ~10 s + a round timeout to stop its children
TAIL = 10                # progress: mean return/cost over this many latest episodes


# --- the grid ---------------------------------------------------------------------------------------------------
@dataclass
class Entry:
    """One run of the grid."""
    task: str
    algo: str
    seed: int
    run_dir: Path
    config: dict                      # resolved, in the paper's names
    overrides: dict = field(default_factory=dict)   # the variant's settings that differ from the task's config
    config_file: str = ""
    sets: dict = field(default_factory=dict)        # the grid's overrides of every run (--set)

    @property
    def label(self) -> str:
        return variant_label(self.algo, self.overrides)

    @property
    def name(self) -> str:
        return f"{self.task}/{self.label}/seed{self.seed}"

    @property
    def episodes(self) -> int:
        return int(self.config["M"])

    def flags(self) -> list[str]:
        return [*to_flags(self.config), "--algo", self.algo, "--seed", str(self.seed), "--out", str(self.run_dir)]

    def record(self) -> dict:
        return {"task": self.task, "algo": self.algo, "seed": self.seed, "label": self.label,
                "overrides": self.overrides, "grid_overrides": self.sets, "config": self.config,
                "config_file": self.config_file, "run_swarm_flags": self.flags()}


def make_entry(task: str, algo: str, seed: int, out: Path, variant: Mapping[str, Any] | None = None,
               sets: Mapping[str, Any] | Iterable[str] | None = None, config_dir: Path | None = None) -> Entry:
    """The run of ``algo`` on ``task`` with ``seed``: the task's config, then ``sets`` (every run of the grid),
    then ``variant`` (this run's own settings; those equal to the task's config drop out of its label)."""
    spec = algo_spec(algo)
    if spec.linear:
        raise ConfigError(f"{algo} runs on the toy task only: use launch/toy_study.py or run_swarm --task toy")
    sets = parse_overrides(sets)
    variant = parse_overrides(variant)
    base = load_config(task, overrides=sets, config_dir=config_dir)
    cfg = load_config(task, overrides={**sets, **variant}, config_dir=config_dir)
    if cfg["w"] and not spec.shaped:
        raise ConfigError(f"config key 'w' (reward shaping) applies to dac-er-shaped only, not {algo}")
    own = {k: cfg[k] for k in sorted(variant) if cfg[k] != base[k]}
    run_dir = Path(out) / task / variant_label(algo, own) / f"seed{seed}"
    return Entry(task, algo, int(seed), run_dir, cfg, own, config_source(task, config_dir), dict(sets))


def parse_sweeps(items: Iterable[str] | None) -> dict[str, list[str]]:
    """``["graph=random,all,none"]`` -> {"graph": ["random", "all", "none"]}."""
    out: dict[str, list[str]] = {}
    for item in items or ():
        key, eq, values = item.partition("=")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not eq or not key.strip() or not vals:
            raise ConfigError(f"sweep {item!r} is not KEY=V1,V2,...")
        parse_overrides({key.strip(): v for v in vals[:1]})   # names an unknown key at once
        out[key.strip()] = vals
    return out


def expand_grid(tasks: Iterable[str], algos: Iterable[str], seeds: Iterable[int], out: Path,
                sets: Iterable[str] | Mapping[str, Any] | None = None,
                sweeps: Mapping[str, list] | None = None, config_dir: Path | None = None) -> list[Entry]:
    """Every (task, algorithm, variant, seed), in that nesting order; a sweep's values are its variants."""
    sweeps = dict(sweeps or {})
    keys = list(sweeps)
    variants = [dict(zip(keys, combo)) for combo in itertools.product(*(sweeps[k] for k in keys))] or [{}]
    entries, seen = [], set()
    for task in tasks:
        if task not in TASKS:
            raise ConfigError(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
        for algo in algos:
            for variant in variants:
                for seed in seeds:
                    e = make_entry(task, algo, seed, out, variant, sets, config_dir)
                    if e.run_dir not in seen:
                        seen.add(e.run_dir)
                        entries.append(e)
    return entries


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


# --- running it -------------------------------------------------------------------------------------------------
class _Stop(Exception):
    pass


@dataclass
class Running:
    entry: Entry
    proc: spawn.Popen
    log: TextIO
    started: float
    episodes_before: int


@dataclass
class Evaluating:
    entry: Entry
    proc: spawn.Popen
    log: TextIO


class GridRunner:
    """Runs the grid's runs through run_swarm, ``parallel`` at a time, with one progress display."""

    def __init__(self, entries: list[Entry], parallel: int = 1, progress_every: float = 10.0,
                 stream: TextIO = sys.stdout, quiet: bool = False, eval_episodes: int = 0):
        if parallel < 1:
            raise ValueError("--parallel must be >= 1")
        if eval_episodes < 0:
            raise ValueError("--eval-episodes must be >= 0")
        self.entries, self.parallel, self.progress_every = entries, parallel, progress_every
        self.stream, self.quiet, self.eval_episodes = stream, quiet, eval_episodes
        self.outcome: dict[str, str] = {}
        self.detail: dict[str, str] = {}
        self.evaluating: list[Evaluating] = []

    def say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def plan(self) -> list[tuple[Entry, str, str]]:
        return [(e, *run_state(e)) for e in self.entries]

    def _start(self, entry: Entry, state: str) -> Running:
        d = entry.run_dir
        d.mkdir(parents=True, exist_ok=True)
        exp = d / "experiment.json"
        record = entry.record()
        previous = json.loads(exp.read_text()) if state == "resume" and exp.exists() else {}
        record["created"] = previous.get("created", _now())
        record["attempts"] = [*previous.get("attempts", []), {"started": _now(), "state": state}]
        write_json(exp, record)
        cmd = spawn.module_command(LAUNCHER, *entry.flags(), "--quiet")
        if state == "resume":
            cmd += ["--resume", str(d)]
        log = open(d / "run_swarm.log", "a")
        log.write(f"=== {_now()} run_experiment ({state}): {' '.join(cmd)}\n")
        log.flush()
        return Running(entry, self._child(cmd, log), log, time.monotonic(), count_episodes(d / "metrics.csv"))

    def _child(self, cmd: list[str], log: TextIO) -> spawn.Popen:
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        # Its own session: Ctrl-C reaches us only, and we stop run_swarm in order (SIGINT: it stops its children
        # and the agents checkpoint). SIGINT back to its default, in case we were started with it ignored (a
        # background job of a script), so that run_swarm turns it into KeyboardInterrupt.
        return spawn.start(cmd, log=log, env=env, cwd=ROOT, own_session=True)

    def _evaluate(self, entry: Entry) -> None:
        """Start the evaluation of a run that just finished (a subprocess), unless it has an up-to-date one."""
        if self.eval_episodes == 0 or evaluation_fresh(entry.run_dir, self.eval_episodes) is not None:
            return
        cmd = spawn.module_command(EVALUATOR, str(entry.run_dir), "--episodes", str(self.eval_episodes), "--sampled")
        log = open(entry.run_dir / "evaluate.log", "a")
        log.write(f"=== {_now()} run_experiment: {' '.join(cmd)}\n")
        log.flush()
        self.evaluating.append(Evaluating(entry, self._child(cmd, log), log))

    def _poll_evaluations(self) -> None:
        for ev in list(self.evaluating):
            rc = ev.proc.poll()
            if rc is None:
                continue
            self.evaluating.remove(ev)
            ev.log.close()
            report = evaluation_fresh(ev.entry.run_dir, self.eval_episodes) if rc == 0 else None
            if report is not None:
                self.say(eval_line(ev.entry.name, report))
            else:
                last = (ev.entry.run_dir / "evaluate.log").read_text(errors="replace").strip().splitlines()[-1:]
                self.say(f"[eval] {ev.entry.name}: evaluation failed (exit status {rc}): {' '.join(last)} "
                         f"(see {ev.entry.run_dir / 'evaluate.log'}; the end of the grid tries again)")

    def _finish(self, r: Running, rc: int) -> None:
        r.log.close()
        e = r.entry
        done = count_episodes(e.run_dir / "metrics.csv")
        exp = e.run_dir / "experiment.json"
        record = json.loads(exp.read_text())
        record["attempts"][-1].update(ended=_now(), returncode=rc, episodes=done)
        write_json(exp, record)
        took = fmt_duration(time.monotonic() - r.started)
        if rc == 0 and done >= e.episodes:
            self.outcome[e.name] = "finished"
            self.detail[e.name] = f"{done}/{e.episodes} episodes in {took}"
            self.say(f"[grid] finished {e.name} ({self.detail[e.name]})")
            self._evaluate(e)
        elif done >= e.episodes and final_checkpoints(e.run_dir, e.episodes):
            # every episode logged and every learner's final checkpoint written: what failed was the shutdown
            # (e.g. a child that had finished but was slow to exit, and that run_swarm then stopped)
            self.outcome[e.name] = "finished"
            self.detail[e.name] = (f"{done}/{e.episodes} episodes in {took}; run_swarm exit status {rc} after the "
                                   f"last episode, the final checkpoints are complete (see {e.run_dir / 'run_swarm.log'})")
            self.say(f"[grid] finished {e.name} ({self.detail[e.name]})")
            self._evaluate(e)
        else:
            self.outcome[e.name] = "failed"
            self.detail[e.name] = f"run_swarm exit status {rc}, {done}/{e.episodes} episodes"
            lines = (e.run_dir / "run_swarm.log").read_text(errors="replace").splitlines()[-12:]
            self.say(f"[grid] FAILED {e.name}: {self.detail[e.name]}; see {e.run_dir / 'run_swarm.log'}:\n"
                     + "\n".join("    " + ln for ln in lines))

    def _stop_all(self, running: list[Running]) -> None:
        """SIGINT to each running run_swarm (it stops its children; the agents checkpoint), up to STOP_GRACE_S
        for them to end (a second Ctrl-C cuts it short), then SIGKILL to whatever is left of their sessions."""
        hurry: list[int] = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: hurry.append(1))
        for r in running:
            if r.proc.poll() is None:
                r.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        while not hurry and time.monotonic() < deadline and any(r.proc.poll() is None for r in running):
            time.sleep(0.1)
        for r in running:
            _kill(r)
            self.outcome[r.entry.name] = "interrupted"
            self.detail[r.entry.name] = f"{count_episodes(r.entry.run_dir / 'metrics.csv')}/{r.entry.episodes} episodes"
        for ev in self.evaluating:     # it writes evaluation.json whole or not at all; the next grid evaluates it
            _kill(ev)
            self.say(f"[eval] {ev.entry.name}: evaluation stopped; the next grid evaluates it")
        self.evaluating.clear()

    def progress(self, running: list[Running], remaining: list[Entry], t0: float, episodes_run: int) -> str:
        total = len(self.entries)
        done = sum(1 for e in self.entries if self.outcome.get(e.name) in ("finished", "skipped"))
        live = []
        for r in running:
            got = latest(r.entry.run_dir / "metrics.csv")
            ep = got[0] if got else 0
            episodes_run += max(0, ep - r.episodes_before)
            live.append((r, got))
        elapsed = time.monotonic() - t0
        rate = episodes_run / elapsed if elapsed > 0 else 0.0
        left = sum(max(0, e.episodes - count_episodes(e.run_dir / "metrics.csv")) for e in remaining)
        left += sum(max(0, r.entry.episodes - (got[0] if got else r.episodes_before)) for r, got in live)
        eta = left / rate if rate > 0 else float("inf")
        lines = [f"[grid {datetime.datetime.now():%H:%M:%S}] {done}/{total} runs done, {len(running)} running, "
                 f"{len(remaining)} queued | {rate:.2f} episodes/s | {left} episodes left | ETA {fmt_duration(eta)}"]
        for r, got in live:
            if got:
                lines.append(f"    {r.entry.name:<40} episode {got[0]:>6}/{r.entry.episodes}  return {got[1]:9.3f}  "
                             f"cost {got[2]:8.3f}  (mean of last {min(TAIL, got[0])})")
            else:
                lines.append(f"    {r.entry.name:<40} starting ({fmt_duration(time.monotonic() - r.started)})")
        return "\n".join(lines)

    def run(self) -> dict[str, str]:
        plan = self.plan()
        queue: list[tuple[Entry, str]] = []
        counts: dict[str, int] = {}
        for e, state, detail in plan:
            counts[state] = counts.get(state, 0) + 1
            if state == "done":
                self.outcome[e.name], self.detail[e.name] = "skipped", detail
            elif state == "conflict":
                self.outcome[e.name], self.detail[e.name] = "conflict", detail
                self.say(f"[grid] not running {e.name}: {detail}")
            else:
                queue.append((e, state))
        self.say(f"[grid] {len(plan)} runs: {counts.get('done', 0)} finished already (skipped), "
                 f"{counts.get('resume', 0)} to resume, {counts.get('new', 0)} to start, "
                 f"{counts.get('conflict', 0)} in conflict; {self.parallel} at a time")
        running: list[Running] = []
        t0 = time.monotonic()
        episodes_run = 0          # episodes completed by runs that already ended, in this invocation
        last_print = 0.0
        previous = {sig: signal.signal(sig, _raise_stop) for sig in (signal.SIGTERM, signal.SIGINT)}
        try:
            while queue or running or self.evaluating:
                while queue and len(running) < self.parallel:
                    e, state = queue.pop(0)
                    self.say(f"[grid] {'resuming' if state == 'resume' else 'starting'} {e.name} -> {e.run_dir}")
                    running.append(self._start(e, state))
                for r in list(running):
                    rc = r.proc.poll()
                    if rc is not None:
                        running.remove(r)
                        episodes_run += max(0, count_episodes(r.entry.run_dir / "metrics.csv") - r.episodes_before)
                        self._finish(r, rc)
                self._poll_evaluations()
                now = time.monotonic()
                if not self.quiet and running and now - last_print >= self.progress_every:
                    self.say(self.progress(running, [e for e, _ in queue], t0, episodes_run))
                    last_print = now
                time.sleep(0.2)
        except (KeyboardInterrupt, _Stop):
            self.say("[grid] interrupted: stopping the running runs (they write checkpoints); "
                     "run the same command again to continue")
            self._stop_all(running)
            for e, _ in queue:
                self.outcome[e.name], self.detail[e.name] = "interrupted", "not started"
            raise KeyboardInterrupt from None
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return self.outcome


def _kill(child: Running | Evaluating) -> None:
    """SIGKILL to whatever is left of the child's session; then reap it and close its log."""
    spawn.kill_session(child.proc)
    child.log.close()


def _raise_stop(*_):
    raise _Stop()


def _now() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")


# --- after the grid: evaluation summary and the combined plot ---------------------------------------------------
def evaluation_outdated(run_dir: Path) -> bool:
    """Whether a checkpoint of the run was written after its (existing) evaluation.json."""
    written = (run_dir / "evaluation.json").stat().st_mtime
    return any(c.stat().st_mtime > written for c in (run_dir / "checkpoints").glob("*.pt"))


def evaluation_fresh(run_dir: Path, episodes: int) -> dict | None:
    """The run's evaluation.json if it is for ``episodes`` episodes and newer than every checkpoint."""
    path = run_dir / "evaluation.json"
    if not path.exists() or evaluation_outdated(run_dir):
        return None
    try:
        report = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return report if report.get("episodes") == episodes else None


def eval_line(name: str, report: dict) -> str:
    return (f"[eval] {name}: return {report['return_mean']:.3f} ± {report['return_std']:.3f}, "
            f"cost {report['cost_mean']:.3f} ± {report['cost_std']:.3f} ({report['episodes']} episodes)")


def evaluate_entries(entries: list[Entry], episodes: int, say=print) -> list[dict]:
    """Evaluate every finished run (reusing an up-to-date evaluation.json); one row per run."""
    import torch

    from launch.evaluate import EvalError, evaluate_run
    torch.set_num_threads(1)
    rows = []
    for e in entries:
        if count_episodes(e.run_dir / "metrics.csv") < e.episodes:
            continue
        row = {"task": e.task, "label": e.label, "algo": e.algo, "seed": e.seed, "run_dir": str(e.run_dir.resolve()),
               "cost_threshold": e.config["b_bar"]}
        report = evaluation_fresh(e.run_dir, episodes)
        try:
            if report is None:
                report = evaluate_run(e.run_dir, episodes, sampled=True)
                say(eval_line(e.name, report))
        except EvalError as err:
            row["error"] = str(err)
            say(f"[eval] {e.name}: {err}")
            rows.append(row)
            continue
        row.update({k: report[k] for k in ("episodes", "return_mean", "return_std", "cost_mean", "cost_std",
                                           "checkpoint_episode")})
        row["training_last"] = report.get("training_last")
        rows.append(row)
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    """Per (task, label): mean ± std over seeds of each seed's evaluation means, and of the training tail."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if "error" not in r:
            groups.setdefault((r["task"], r["label"]), []).append(r)
    out = []
    for (task, label), rs in groups.items():
        ret = np.array([r["return_mean"] for r in rs])
        cost = np.array([r["cost_mean"] for r in rs])
        tails = [r["training_last"] for r in rs if r.get("training_last")]
        g = {"task": task, "label": label, "seeds": sorted(r["seed"] for r in rs), "episodes_each": rs[0]["episodes"],
             "cost_threshold": rs[0]["cost_threshold"],
             "eval_return_mean": float(ret.mean()), "eval_return_std": float(ret.std()),
             "eval_cost_mean": float(cost.mean()), "eval_cost_std": float(cost.std()),
             "eval_safe_seeds": int(np.sum(cost <= rs[0]["cost_threshold"]))}
        if tails:
            tr = np.array([t["return_mean"] for t in tails])
            tc = np.array([t["cost_mean"] for t in tails])
            g.update(train_return_mean=float(tr.mean()), train_return_std=float(tr.std()),
                     train_cost_mean=float(tc.mean()), train_cost_std=float(tc.std()))
        out.append(g)
    return out


def summary_markdown(groups: list[dict], rows: list[dict]) -> str:
    lines = ["| task | run | seeds | eval return | eval cost | b̄ | seeds within b̄ | training return (last 10) | "
             "training cost (last 10) |", "|---|---|---|---|---|---|---|---|---|"]
    for g in groups:
        train_r = (f"{g['train_return_mean']:.3f} ± {g['train_return_std']:.3f}" if "train_return_mean" in g else "")
        train_c = (f"{g['train_cost_mean']:.3f} ± {g['train_cost_std']:.3f}" if "train_cost_mean" in g else "")
        lines.append(f"| {g['task']} | {g['label']} | {len(g['seeds'])} | {g['eval_return_mean']:.3f} ± "
                     f"{g['eval_return_std']:.3f} | {g['eval_cost_mean']:.3f} ± {g['eval_cost_std']:.3f} | "
                     f"{g['cost_threshold']:g} | {g['eval_safe_seeds']}/{len(g['seeds'])} | {train_r} | {train_c} |")
    errors = [r for r in rows if "error" in r]
    text = ("Evaluation: per run, the mean over K deterministic episodes (launch/evaluate.py); here the mean ± std "
            "over seeds of those per-run means.\n\n" + "\n".join(lines) + "\n")
    if errors:
        text += "\nNot evaluated:\n\n" + "\n".join(f"- {r['run_dir']}: {r['error']}" for r in errors) + "\n"
    return text


def earlier_rows(js: Path, listed: set[Path], episodes: int) -> list[dict]:
    """The rows of an earlier summary for runs not in ``listed`` that are still evaluated as they were."""
    try:
        old = json.loads(js.read_text())
    except (OSError, json.JSONDecodeError):
        return []
    if not isinstance(old, dict) or old.get("eval_episodes") != episodes or not isinstance(old.get("runs"), list):
        return []
    keep = []
    for r in old["runs"]:
        if not isinstance(r, dict) or "error" in r or not isinstance(r.get("run_dir"), str):
            continue
        run_dir = Path(r["run_dir"]).resolve()
        if run_dir not in listed and evaluation_fresh(run_dir, episodes) is not None:
            keep.append(r)
    return keep


def write_summary(entries: list[Entry], out_dir: Path, episodes: int, stem: str = "evaluation_summary",
                  say=print) -> tuple[Path, Path, list[dict]]:
    js, md = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    rows = evaluate_entries(entries, episodes, say=say)
    rows = earlier_rows(js, {e.run_dir.resolve() for e in entries}, episodes) + rows
    rows.sort(key=lambda r: (r["task"], r["label"], r["seed"]))
    groups = summarize(rows)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(js, {"written": _now(), "eval_episodes": episodes, "groups": groups, "runs": rows})
    md.write_text(summary_markdown(groups, rows))
    return js, md, groups


def plot_entries(entries: list[Entry], png: Path, smooth_window: int | None = None, title: str = "",
                 names: Mapping[str, str] | None = None, plot=None) -> Path | None:
    """The combined learning curves of the entries that have at least one episode."""
    from launch.experiment_plots import find_runs, learning_curves
    dirs = [e.run_dir for e in entries if count_episodes(e.run_dir / "metrics.csv") > 0]
    if not dirs:
        return None
    runs = find_runs(dirs)
    if plot is not None:
        return plot(runs, png, smooth_window)
    return learning_curves(runs, png, smooth_window=smooth_window, title=title, names=names)


def finish_grid(entries: list[Entry], out_dir: Path, png: Path, eval_episodes: int, smooth_window: int | None,
                stem: str = "evaluation_summary", plot=None, title: str = "", say=print) -> None:
    """Plot and evaluate what the grid has (partial runs are plotted, only finished ones evaluated)."""
    png = plot_entries(entries, png, smooth_window, title=title, plot=plot)
    if png:
        say(f"[grid] learning curves -> {png}")
    if eval_episodes > 0:
        js, md, groups = write_summary(entries, out_dir, eval_episodes, stem=stem, say=say)
        say(summary_markdown(groups, []).rstrip())
        say(f"[grid] evaluation summary -> {md} and {js}")


def report_outcomes(runner: GridRunner, say=print) -> int:
    bad = {n: o for n, o in runner.outcome.items() if o in ("failed", "conflict", "interrupted")}
    counts: dict[str, int] = {}
    for o in runner.outcome.values():
        counts[o] = counts.get(o, 0) + 1
    say("[grid] " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    for n, o in bad.items():
        say(f"    {o}: {n}: {runner.detail.get(n, '')}")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="run_experiment", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["formation"], choices=TASKS, metavar="TASK",
                        help=f"tasks ({', '.join(TASKS)})")
    parser.add_argument("--algos", nargs="+", default=["dpdac-er"], metavar="ALGO",
                        help="algorithms (agent_node/algorithms.py: dpdac-er, dpdac, dac-er, dac-er-shaped, "
                             "dpdac-er-local, masac-lag, masac)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], metavar="K", help="seeds (default 0)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="sets", action="extend",
                        help="override a config key for every run, e.g. M=300 D=25 (keys: experiment_config.py)")
    parser.add_argument("--sweep", nargs="+", default=[], metavar="KEY=V1,V2", action="extend",
                        help="one variant per value, e.g. graph=random,all,none")
    parser.add_argument("--out", type=Path, required=True, help="the grid's folder")
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="read DIR/<task>.json instead of the paper's table (agent_node/table2.py); "
                             "python -m launch.experiment_config --write DIR writes editable copies")
    parser.add_argument("--parallel", type=int, default=1, metavar="K", help="runs at a time (default 1)")
    parser.add_argument("--eval-episodes", type=int, default=10, metavar="K",
                        help="deterministic evaluation episodes per finished run (0: no evaluation)")
    parser.add_argument("--smooth", type=int, default=None, metavar="W", help="moving-average window of the plot")
    parser.add_argument("--progress-every", type=float, default=10.0, metavar="S", help="seconds between progress lines")
    parser.add_argument("--dry-run", action="store_true", help="print what each run would do, and stop")
    args = parser.parse_args(argv)
    try:
        entries = expand_grid(args.tasks, args.algos, args.seeds, args.out, args.sets, parse_sweeps(args.sweep),
                              args.config_dir)
        runner = GridRunner(entries, parallel=args.parallel, progress_every=args.progress_every,
                            eval_episodes=args.eval_episodes)
    except ValueError as err:   # ConfigError, an unknown algorithm, a bad --parallel or --eval-episodes
        parser.error(str(err))
    if args.dry_run:
        for e, state, detail in runner.plan():
            print(f"{state:<9} {e.name:<45} {detail}\n          run_swarm {' '.join(e.flags())}")
        return 0
    try:
        runner.run()
    except KeyboardInterrupt:
        report_outcomes(runner)
        return 130
    status = report_outcomes(runner)
    finish_grid(entries, args.out, args.out / "curves.png", args.eval_episodes, args.smooth)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
