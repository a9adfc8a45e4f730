"""The grid runner: the grid's runs through run_swarm (python -m launch.run_swarm), ``parallel`` at a time,
each finished run evaluated beside the next (python -m launch.evaluate), with one progress display and a
clean stop on Ctrl-C (and on any error that ends the loop)."""
from __future__ import annotations

import datetime
import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from launch import spawn
from launch.common import write_json
from launch.experiment.grid import Entry
from launch.experiment.state import (TAIL, count_episodes, final_checkpoints, fmt_duration, latest, now_text,
                                     run_state)
from launch.experiment.summary import eval_line, evaluation_fresh


ROOT = Path(__file__).resolve().parents[2]   # the children run here (python -m finds the packages)
LAUNCHER = "launch.run_swarm"    # started as python -m ...
EVALUATOR = "launch.evaluate"
STOP_GRACE_S = 40.0      # run_swarm needs up to ~10 s + a round timeout to stop its children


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
        record["created"] = previous.get("created", now_text())
        record["attempts"] = [*previous.get("attempts", []), {"started": now_text(), "state": state}]
        write_json(exp, record)
        cmd = spawn.module_command(LAUNCHER, *entry.flags(), "--quiet")
        if state == "resume":
            cmd += ["--resume", str(d)]
        log = open(d / "run_swarm.log", "a")
        log.write(f"=== {now_text()} run_experiment ({state}): {' '.join(cmd)}\n")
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
        log.write(f"=== {now_text()} run_experiment: {' '.join(cmd)}\n")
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
        record["attempts"][-1].update(ended=now_text(), returncode=rc, episodes=done)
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
        except BaseException:
            # anything else that ends the loop (a bug, a test's time limit) must not leave the runs behind:
            # they live in their own sessions, so nothing else would stop them
            self.say("[grid] stopped by an error: stopping the running runs (they write checkpoints)")
            self._stop_all(running)
            raise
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
