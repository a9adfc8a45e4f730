"""The child processes of one run on this host (``Swarm``: start, stop, their logs and pids.json), the
process faults the launcher injects into them (``FaultInjector``, logged to faults.csv by ``FaultLog``) and
the supervision that restarts one that dies unplanned (``Supervisor``)."""
from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

from agent_node.exits import EXIT_UNRECOVERABLE
from launch.common import write_json
from launch.faults import Fault, FaultKind, crash_kind
from launch import secure, spawn


ROOT = Path(__file__).resolve().parent.parent   # the children run here (python -m finds the packages)
log = logging.getLogger("run_swarm")
STOP_GRACE_S = 10.0     # SIGTERM -> SIGKILL


class Swarm:
    """The child processes of one run on this host, and the process faults the launcher injects into them."""

    @staticmethod
    def names(roles: list[str], agent_ids: list[int], central: bool) -> list[str]:
        """The processes a launcher with these roles starts."""
        names = [name for name, role in (("env_server", "env"), ("topology", "topology")) if role in roles]
        if "agents" in roles:
            names += ["central"] if central else [f"agent_{i}" for i in agent_ids]
        return names

    def __init__(self, out: Path, config: Path, roles: list[str], agent_ids: list[int], central: bool,
                 watch: secure.LogWatch | None = None):
        self.out, self.config, self.watch = out, config, watch
        (out / "logs").mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                        PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
        # Zenoh 1.10 closes a dead link with a 10 s linger inside one of two rx threads, stalling a process's
        # other links meanwhile (eclipse-zenoh/zenoh#2350); more rx workers keep the live links flowing
        self.env.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 4))")
        if watch is not None:   # Zenoh logs what it refuses; the watch counts it
            self.env.setdefault("RUST_LOG", secure.RUST_LOG)
        self.commands: dict[str, list[str]] = {}
        if "env" in roles:
            self.commands["env_server"] = ["-m", "env_server"]
        if "topology" in roles:
            self.commands["topology"] = ["-m", "topology"]
        if "agents" in roles:
            if central:
                self.commands["central"] = ["-m", "agent_node", "--central"]
            else:
                for i in agent_ids:
                    self.commands[f"agent_{i}"] = ["-m", "agent_node", "--agent-id", str(i)]
        self.procs: dict[str, spawn.Popen] = {}
        self.down: set[str] = set()     # killed by a fault, waiting for their restart
        for name in self.commands:
            self.start(name)

    def start(self, name: str, *extra: str) -> None:
        log_path = self.out / "logs" / f"{name}.log"
        cmd = [sys.executable, *self.commands[name], "--config", str(self.config), *extra]
        # a terminal's Ctrl-C reaches the launcher only: it stops the children in order (``stop``)
        if self.watch is not None:
            self.procs[name] = spawn.start(cmd, stdout=spawn.PIPE, env=self.env, cwd=ROOT, ignore_sigint=True)
            self.watch.attach(name, self.procs[name].stdout, log_path)
        else:
            self.procs[name] = spawn.start(cmd, log=log_path, env=self.env, cwd=ROOT, ignore_sigint=True)
        self.down.discard(name)
        pids = self.out / "pids.json"
        known = json.loads(pids.read_text()) if pids.exists() else {}
        write_json(pids, {**known, name: self.procs[name].pid}, sort_keys=True)

    def failed(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs.items() if n not in self.down and p.poll() not in (None, 0)]

    def stop(self, grace_s: float = STOP_GRACE_S, episode_first: bool = False) -> None:
        """Stop every child: SIGTERM, ``grace_s``, SIGKILL. ``episode_first`` (an interrupted run): the env server
        first, alone, for up to ``grace_s``: it finishes the episode under way, writes its row and tells the
        agents to stop, so that they checkpoint at that episode's end and a resumed run goes on exactly where
        this one stopped."""
        env = self.procs.get("env_server")
        if episode_first and env is not None and env.poll() is None:
            env.send_signal(signal.SIGCONT)
            env.send_signal(signal.SIGTERM)
            try:
                env.wait(timeout=grace_s)
            except spawn.TimeoutExpired:
                log.warning("the env server did not finish its episode within %.0f s; stopping every process", grace_s)
            except KeyboardInterrupt:   # a second Ctrl-C: no more waiting
                pass
        spawn.stop_all(self.procs.values(), grace_s)

    def tail(self, name: str, lines: int = 8) -> str:
        text = (self.out / "logs" / f"{name}.log").read_text(errors="replace").splitlines()
        return "\n".join("    " + line for line in text[-lines:])


def restart_args(name: str) -> list[str]:
    """What a restarted child is started with: the env server continues the metrics, the others need nothing
    (an agent loads its checkpoint by itself)."""
    return ["--resume"] if name == "env_server" else []


def how_it_ended(rc: int) -> str:
    """``exited with status 2`` or ``exited with status -9 (SIGKILL)``."""
    if rc < 0:
        try:
            return f"exited with status {rc} ({signal.Signals(-rc).name})"
        except ValueError:
            pass
    return f"exited with status {rc}"


def death_action(rc: int) -> str:
    """The action column of faults.csv for a death: the signal that ended the process, or ``exit_<status>``."""
    if rc < 0:
        try:
            return signal.Signals(-rc).name
        except ValueError:
            pass
    return f"exit_{rc}"


class FaultLog:
    """RUN_DIR/faults.csv: one row per injected fault, unplanned death and restart (created at the first one)."""

    HEADER = "time_s,episode,kind,target,action\n"

    def __init__(self, out: Path):
        self.path = out / "faults.csv"
        self.started = time.monotonic()

    def write(self, episode: int, kind: str, target: str, action: str) -> None:
        new = not self.path.exists()
        with open(self.path, "a") as fh:
            fh.write((self.HEADER if new else "") + f"{time.monotonic() - self.started:.3f},{episode},{kind},{target},"
                     f"{action}\n")
        log.info("fault: %s %s at episode %d%s", action, target, episode, f" ({kind})" if kind else "")


class FaultInjector:
    """Carries out the scheduled process faults as the run reaches their episodes; logs each to faults.csv."""

    def __init__(self, swarm: Swarm, faults: list[Fault], faults_log: FaultLog):
        self.swarm, self.pending = swarm, sorted(faults, key=lambda f: f.at_episode)
        self.timers: list[tuple[float, str, str]] = []   # (when, action, target)
        self._log = faults_log.write

    def poll(self, episodes_done: int) -> None:
        now = time.monotonic()
        while self.pending and self.pending[0].at_episode <= episodes_done:
            fault = self.pending.pop(0)
            target = fault.target()
            proc = self.swarm.procs.get(target)
            if proc is None or proc.poll() is not None:
                continue
            if fault.kind is FaultKind.PAUSE_AGENT:
                proc.send_signal(signal.SIGSTOP)
                self.timers.append((now + fault.seconds, "SIGCONT", target))
                self._log(episodes_done, fault.kind.value, target, "SIGSTOP")
            else:
                self.swarm.down.add(target)
                proc.kill()
                proc.wait()
                self.timers.append((now + fault.seconds, "restart", target))
                self._log(episodes_done, fault.kind.value, target, "SIGKILL")
        for timer in [t for t in self.timers if t[0] <= now]:
            self.timers.remove(timer)
            _, action, target = timer
            if action == "SIGCONT":
                self.swarm.procs[target].send_signal(signal.SIGCONT)
            else:
                self.swarm.start(target, *restart_args(target))
            self._log(episodes_done, "", target, action)


class Supervisor:
    """Restarts a child that died unplanned (a non-zero status or a signal the launcher did not send), as an
    injected kill is restarted, after an exponential backoff and at most ``max_restarts`` times per process.
    A child that exits 0 (an agent after the last episode) has not died. Every death and restart goes to
    faults.csv with the process's crash kind (crash_agent, crash_env, crash_topology)."""

    def __init__(self, swarm: Swarm, faults_log: FaultLog, max_restarts: int, backoff_s: float, backoff_max_s: float):
        self.swarm, self.faults = swarm, faults_log
        self.max_restarts, self.backoff_s, self.backoff_max_s = max_restarts, backoff_s, backoff_max_s
        self.restarts: dict[str, int] = {}
        self.waiting: dict[str, float] = {}   # name -> when to restart it

    def delay(self, restarts_so_far: int) -> float:
        return min(self.backoff_s * 2.0 ** restarts_so_far, self.backoff_max_s)

    def poll(self, episode) -> str | None:
        """Notice deaths and carry out restarts that are due; ``episode()`` counts the logged episodes. Returns
        the one-line reason the run must stop (a process died with its restarts used up), else None."""
        now = time.monotonic()
        for name, rc in self.swarm.failed():
            self.swarm.down.add(name)   # dead: not a failure any more, but waiting for its restart
            done = self.restarts.get(name, 0)
            kind = crash_kind(name).value
            self.faults.write(episode(), kind, name, death_action(rc))
            if done >= self.max_restarts or rc == EXIT_UNRECOVERABLE:
                if rc == EXIT_UNRECOVERABLE and self.max_restarts:   # its own log says why; restarting cannot help
                    reason = f"{name} {how_it_ended(rc)} (cannot take part in this run: not restarted); stopping the swarm"
                elif not self.max_restarts:   # --no-supervise / --max-restarts 0: the old fail-fast wording
                    reason = f"{name} {how_it_ended(rc)}; stopping the swarm"
                else:
                    reason = (f"{name} {how_it_ended(rc)} again after {done} restart{'s' * (done != 1)} "
                              f"(--max-restarts {self.max_restarts}); stopping the swarm")
                self.faults.write(episode(), kind, name, "give_up")
                log.error("%s. Last lines of its log:\n%s", reason, self.swarm.tail(name))
                return reason
            wait = self.delay(done)
            self.restarts[name] = done + 1
            self.waiting[name] = now + wait
            log.warning("%s %s unplanned; restart %d of at most %d in %.1f s. Last lines of its log:\n%s", name,
                        how_it_ended(rc), done + 1, self.max_restarts, wait, self.swarm.tail(name))
        for name, when in list(self.waiting.items()):
            if when <= now:
                del self.waiting[name]
                self.swarm.start(name, *restart_args(name))
                self.faults.write(episode(), crash_kind(name).value, name, "restart")
        return None
