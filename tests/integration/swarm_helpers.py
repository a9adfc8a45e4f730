"""Run the real launcher (real OS processes, real Zenoh on loopback) from tests, and always clean up."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / "launch" / "run_swarm.py"
# Small and fast: batch 25 = one episode, so every episode from the first does a gradient step.
FAST = ["--batch-size", "25", "--buffer-size", "5000", "--hidden", "32", "--checkpoint-every", "0"]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@contextmanager
def swarm(out: Path, *args: str, timeout_s: float = 240.0, cwd: Path | None = None):
    """Start run_swarm in its own process group (in ``cwd``, default the repository root, which a relative
    ``out`` is taken against); yields the Popen; kills the whole group on exit."""
    cmd = [sys.executable, str(LAUNCHER), "--out", str(out), "--quiet", *args]
    where = Path(cwd) if cwd is not None else ROOT
    log = open((where / out).parent / f"{Path(out).name}.launcher.log", "w")
    # SIGINT at its default, as a terminal starts a program: pytest run in the background of a script inherits
    # SIGINT ignored, and the Ctrl-C tests would then see a launcher that never hears its Ctrl-C
    proc = subprocess.Popen(cmd, cwd=str(where), stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=_default_sigint)
    proc.deadline = time.monotonic() + timeout_s
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        else:
            try:  # children of a finished launcher must be gone too
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        log.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as fh:  # a zombie is not alive
        return fh.read().split()[2] != "Z"


def wait_gone(pids, timeout_s: float = 20.0) -> list[int]:
    """Wait until none of ``pids`` is alive; those still alive after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        left = [p for p in pids if alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


def finish(proc: subprocess.Popen) -> int:
    return proc.wait(timeout=max(1.0, proc.deadline - time.monotonic()))


def run(out: Path, *args: str, timeout_s: float = 240.0) -> int:
    with swarm(out, *args, timeout_s=timeout_s) as proc:
        return finish(proc)


def launcher_log(out: Path) -> str:
    return (out.parent / f"{out.name}.launcher.log").read_text(errors="replace")


def wait_for_file(path: Path, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"launcher exited ({proc.returncode}) before {path} appeared")
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} did not appear within {timeout_s} s")
        time.sleep(0.05)


def wait_rows(path: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> int:
    """Wait until the CSV at ``path`` has at least ``n`` rows, while the swarm still runs; the row count."""
    deadline = time.monotonic() + timeout_s
    while True:
        if path.exists() and len(rows(path)) >= n:
            return len(rows(path))
        assert proc.poll() is None, f"the swarm ended before {path} had {n} rows"
        assert time.monotonic() < deadline, f"{path} never reached {n} rows"
        time.sleep(0.05)


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def survived_and_counted(out: Path, n_agents: int, episodes: int) -> dict[str, dict]:
    """After a hostile run: every episode was played with every agent and no process logged a Python exception.
    Returns each receiver's rejection counters (``agent_<i>``, ``env``, and ``topology`` if it wrote its file)."""
    metrics = rows(out / "metrics.csv")
    assert len(metrics) == episodes and all(int(r["agents_ready"]) == n_agents for r in metrics)
    for log in (out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(), log.name
    counted = {f"agent_{i}": rows(out / f"agent_{i}.csv")[-1] for i in range(n_agents)}
    counted["env"] = json.loads((out / "env_server.json").read_text())["rejects"]
    if (out / "topology.json").exists():
        counted["topology"] = json.loads((out / "topology.json").read_text())["rejects"]
    return counted


def config(out: Path) -> dict:
    return json.loads((out / "config.json").read_text())


def id_list(text: str) -> set[int]:
    return {int(x) for x in text.split(";") if x != ""}


@contextmanager
def hostile_peer(cfg: dict):
    """A Zenoh peer of our own (the test process) joined to a running swarm through its rendezvous endpoint:
    explicit endpoints, multicast off, closed on the way out."""
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([cfg["net"]["rendezvous"]]))
    session = zenoh.open(conf)
    try:
        yield session
    finally:
        session.close()


def wait_peers(session, rid: str, n_agents: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Declarations reach a new peer asynchronously: wait until every agent's liveliness token is seen here,
    then until a publisher on agent 0's step key matches its subscriber."""
    from swarm_proto import keys
    deadline = time.monotonic() + timeout_s
    while len([r for r in session.liveliness().get(keys.alive_agents(rid), timeout=1.0) if r.ok]) < n_agents:
        assert proc.poll() is None and time.monotonic() < deadline, "agents never became visible"
        time.sleep(0.05)
    pub = session.declare_publisher(keys.agent_step(rid, 0))
    try:
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "no subscriber matched"
            time.sleep(0.05)
    finally:
        pub.undeclare()

