"""Launch a DPDAC-ER swarm: the env server, the topology service and N agent processes, over Zenoh.

    python launch/run_swarm.py --agents 3 --task formation --episodes 300 --out runs/demo

The launcher never trains. It writes RUN_DIR/config.json (every resolved setting), starts each role as its
own OS process (logs in RUN_DIR/logs/), shows progress, and when the run ends writes RUN_DIR/curves.png from
the env server's RUN_DIR/metrics.csv. Ctrl-C or any child's failure stops every child; the exit status is
0 only when every process finished cleanly.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from a source checkout
    sys.path.insert(0, str(ROOT))

from agent_node.config import LearnerConfig  # noqa: E402
from env_server.server import EnvConfig  # noqa: E402
from launch.plots import plot_run, read_metrics  # noqa: E402
from swarm_proto.config import RunConfig, add_dataclass_args, build, overrides_from_args, write_config  # noqa: E402
from swarm_proto.session import NetConfig  # noqa: E402
from topology.service import TopologyConfig  # noqa: E402

log = logging.getLogger("run_swarm")
SECTIONS = {"run": RunConfig, "net": NetConfig, "env": EnvConfig, "topology": TopologyConfig,
            "learner": LearnerConfig}
STOP_GRACE_S = 10.0


def write_json(path: Path, obj) -> None:
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, dict]:
    parser = argparse.ArgumentParser(prog="run_swarm", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    for cls in SECTIONS.values():
        add_dataclass_args(parser, cls, skip=("run_id",) if cls is RunConfig else ())
    parser.add_argument("--quiet", action="store_true", help="print only the summary")
    args = parser.parse_args(argv)
    sections = {}
    try:
        for name, cls in SECTIONS.items():
            values = overrides_from_args(args, cls)
            if cls is RunConfig:
                values["run_id"] = "r" + uuid.uuid4().hex[:10]
            if cls is NetConfig and "rendezvous" not in values:
                values["rendezvous"] = f"tcp/127.0.0.1:{free_port()}"
            sections[name] = build(cls, values)
        sections["learner"] = sections["learner"].resolved(sections["run"].task)
        sections["learner"].validate()
    except ValueError as err:
        parser.error(str(err))
    return args, sections


class Swarm:
    """The child processes of one run."""

    def __init__(self, out: Path, n_agents: int, config: Path):
        self.out, self.config = out, config
        (out / "logs").mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
                   OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.procs: dict[str, subprocess.Popen] = {}
        roles = [("env_server", ["-m", "env_server"]), ("topology", ["-m", "topology"])]
        roles += [(f"agent_{i}", ["-m", "agent_node", "--agent-id", str(i)]) for i in range(n_agents)]
        for name, args in roles:
            logf = open(out / "logs" / f"{name}.log", "w")
            self.procs[name] = subprocess.Popen([sys.executable, *args, "--config", str(config)], stdout=logf,
                                                stderr=subprocess.STDOUT, env=env, cwd=str(ROOT))
            logf.close()
        write_json(out / "pids.json", {name: p.pid for name, p in self.procs.items()})

    def failed(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() not in (None, 0)]

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def tail(self, name: str, lines: int = 8) -> str:
        text = (self.out / "logs" / f"{name}.log").read_text(errors="replace").splitlines()
        return "\n".join("    " + line for line in text[-lines:])


def progress_line(metrics: Path, episodes: int, started: float) -> str | None:
    m = read_metrics(metrics) if metrics.exists() else {}
    if not m:
        return None
    done = int(m["episode"][-1]) + 1
    last = slice(-min(len(m["episode"]), 20), None)
    rate = done / max(time.monotonic() - started, 1e-9)
    lam = m.get("lambda_mean")
    lam_text = f"  λ {lam[-1]:.3f}" if lam is not None and len(lam) and lam[-1] == lam[-1] else ""
    return (f"episode {done:>6}/{episodes}  return {m['team_return'][last].mean():9.3f}  "
            f"cost {m['team_cost'][last].mean():7.3f}{lam_text}  {rate:5.2f} ep/s  "
            f"ETA {max(0.0, (episodes - done) / max(rate, 1e-9)):6.0f} s")


def main(argv: list[str] | None = None) -> int:
    args, sections = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    run: RunConfig = sections["run"]
    out = Path(run.out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    run.out_dir = str(out)
    config = out / "config.json"
    write_config(config, sections)
    metrics = out / "metrics.csv"
    if metrics.exists():
        metrics.unlink()
    log.info("run %s: %d agents on %s for %d episodes -> %s", run.run_id, run.n_agents, run.task, run.episodes, out)
    started = time.monotonic()
    swarm = Swarm(out, run.n_agents, config)
    status = 0
    last_print = 0.0
    try:
        while True:
            env_rc = swarm.procs["env_server"].poll()
            bad = swarm.failed()
            if bad:
                for name, rc in bad:
                    log.error("%s exited with status %d; stopping the swarm. Last lines of its log:\n%s",
                              name, rc, swarm.tail(name))
                status = 1
                break
            if env_rc == 0:
                deadline = time.monotonic() + STOP_GRACE_S + sections["net"].round_timeout_s
                while time.monotonic() < deadline and any(p.poll() is None for p in swarm.procs.values()):
                    time.sleep(0.1)
                break
            if not args.quiet and time.monotonic() - last_print > 5.0:
                line = progress_line(metrics, run.episodes, started)
                if line:
                    log.info(line)
                last_print = time.monotonic()
            time.sleep(0.2)
    except KeyboardInterrupt:
        log.warning("interrupted: stopping every process")
        status = 130
    finally:
        swarm.stop()
    if status == 0:
        bad = swarm.failed()
        if bad:
            for name, rc in bad:
                log.error("%s exited with status %d. Last lines of its log:\n%s", name, rc, swarm.tail(name))
            status = 1
    wall = time.monotonic() - started
    if metrics.exists():
        plot = plot_run(metrics, out / "curves.png", sections["learner"].cost_threshold,
                        title=f"{run.task}, N={run.n_agents}, seed {run.seed}")
        line = progress_line(metrics, run.episodes, started)
        log.info("%s\nmetrics: %s\nplot:    %s\nlogs:    %s\nwall time %.1f s", line or "", metrics, plot,
                 out / "logs", wall)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
