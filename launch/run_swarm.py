"""Launch a DPDAC-ER swarm: the env server, the topology service and N agent processes, over Zenoh.

    python -m launch.run_swarm --agents 3 --task formation --episodes 300 --out runs/demo

The launcher never trains. It writes RUN_DIR/config.json (every resolved setting), starts each role as its
own OS process (logs in RUN_DIR/logs/), shows progress, and when the run ends writes RUN_DIR/curves.png from
the env server's RUN_DIR/metrics.csv. With tensorboard installed it also mirrors the CSV files into
RUN_DIR/tensorboard/ while the run goes (``launch/tensorboard_log.py``).

A child that dies unplanned (a crash, the OOM killer) is restarted like an injected kill: agents from their
last checkpoint, the env server at the next episode, after a backoff of --restart-backoff-s doubling with each
restart of that process (at most --restart-backoff-max-s), at most --max-restarts times per process. One that
dies once more, or any death with --no-supervise, stops every child and the launcher exits 1 with a one-line
reason. Ctrl-C stops every child (exit 130). The exit status is 0 when the env server played every episode.
"""
from __future__ import annotations

import argparse
import json
import logging
import shutil
import signal
import time
import uuid
from pathlib import Path

from agent_node.algorithms import algo
from agent_node.config import LearnerConfig
from env_server.config import EnvConfig
from env_server.metrics import count_rows
from launch.common import free_port
from launch.faults import parse_fault, random_schedule
from launch.plots import plot_run, read_metrics
from launch.swarm_children import ROOT, FaultInjector, FaultLog, Supervisor, Swarm, how_it_ended
from launch import secure
from launch.tensorboard_log import TensorBoardMirror
from monitor.child import MonitorChild, claim_port, http_port
from swarm_proto.config import (RunConfig, add_dataclass_args, build, cost_threshold, overrides_from_args,
                                write_config)
from swarm_proto.net import NetConfig
from topology.config import TopologyConfig

log = logging.getLogger("run_swarm")
SECTIONS = {"run": RunConfig, "net": NetConfig, "env": EnvConfig, "topology": TopologyConfig,
            "learner": LearnerConfig}
FINISH_GRACE_S = 30.0   # how long children may take to exit once the env server finished the run
# set by --algo, or by the launcher itself
SKIPPED_FLAGS = {RunConfig: ("resume",), LearnerConfig: ("safe", "entropy", "local_critic")}


def _linear_config():
    from agent_node.linear import LinearConfig
    return LinearConfig


ROLES = ("env", "topology", "agents")


def parse_agent_ids(text: str, n_agents: int) -> list[int]:
    """``3-5,7`` -> [3, 4, 5, 7]."""
    ids: set[int] = set()
    for part in filter(None, text.split(",")):
        lo, dash, hi = part.partition("-")
        try:
            ids.update(range(int(lo), int(hi) + 1) if dash else [int(lo)])
        except ValueError:
            raise ValueError(f"bad --agent-ids part {part!r}: use e.g. 0-2,5") from None
    bad = sorted(i for i in ids if not 0 <= i < n_agents)
    if bad or not ids:
        raise ValueError(f"--agent-ids must name agents in [0, {n_agents}), got {text!r}")
    return sorted(ids)


def whole_number(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}")
    return value


def seconds(text: str) -> float:
    """An argparse type: a finite number of seconds >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {text!r}") from None
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {text!r}")
    return value


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, dict]:
    parser = argparse.ArgumentParser(prog="run_swarm", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    for cls in SECTIONS.values():
        add_dataclass_args(parser, cls, skip=SKIPPED_FLAGS.get(cls, ()))
    add_dataclass_args(parser, _linear_config(), flag_prefix="linear_")
    group = parser.add_argument_group("launcher")
    group.add_argument("--resume", type=Path, metavar="RUN_DIR",
                       help="continue a stopped run from its config.json and checkpoints (flags given override it)")
    group.add_argument("--role", default="env,topology,agents",
                       help="which roles to start on this host: any of env, topology, agents")
    group.add_argument("--agent-ids", default="", help="which agents to start here, e.g. 3-5 (default: all)")
    group.add_argument("--fault", action="append", default=[], metavar="SPEC",
                       help="a scheduled process fault, e.g. kill_agent:agent=1,at=10,restart_after=2 or "
                            "pause_agent:agent=0,at=5,for=4 or kill_env:at=8,restart_after=1 (repeatable)")
    group.add_argument("--random-faults", type=int, default=0, metavar="K",
                       help="add K process faults drawn from the run seed")
    group.add_argument("--max-restarts", type=whole_number, default=3, metavar="N",
                       help="restart a process that dies unplanned at most N times, then fail the run "
                            "(0: fail at the first death) (default: %(default)s)")
    group.add_argument("--restart-backoff-s", type=seconds, default=1.0, metavar="S",
                       help="wait S seconds before restarting a process that died, twice as long before each later "
                            "restart of it (default: %(default)s)")
    group.add_argument("--restart-backoff-max-s", type=seconds, default=30.0, metavar="S",
                       help="the longest wait before a restart (default: %(default)s)")
    group.add_argument("--no-supervise", action="store_true",
                       help="do not restart processes that die unplanned: the first death fails the run "
                            "(the same as --max-restarts 0)")
    group.add_argument("--quiet", action="store_true", help="print only the summary")
    group.add_argument("--monitor", type=http_port, default=None, metavar="PORT",
                       help="serve a live monitor of the run at http://127.0.0.1:PORT/ (0: any free port)")
    secure.add_args(group)
    args = parser.parse_args(argv)
    if args.no_supervise:
        args.max_restarts = 0
    sections = {}
    try:
        previous = {}
        if args.resume is not None:
            cfg_path = args.resume / "config.json"
            if not cfg_path.exists():
                raise ValueError(f"--resume {args.resume}: no config.json there")
            previous = json.loads(cfg_path.read_text())
        for name, cls in SECTIONS.items():
            values = {**previous.get(name, {}), **overrides_from_args(args, cls)}
            if cls is RunConfig:
                values.setdefault("run_id", "r" + uuid.uuid4().hex[:10])
                if args.resume is not None:
                    values.update(resume=True, out_dir=str(args.resume))
                    if "run_id" not in overrides_from_args(args, cls):
                        values["run_id"] = "r" + uuid.uuid4().hex[:10]
            if cls is NetConfig and "rendezvous" not in overrides_from_args(args, cls) and (
                    args.resume is not None or "rendezvous" not in values):
                values["rendezvous"] = f"tcp/127.0.0.1:{free_port()}"
            sections[name] = build(cls, values)
        sections["learner"] = sections["learner"].resolved(sections["run"].task)
        sections["learner"].validate()
        spec = algo(sections["learner"].algo)
        linear_values = {**previous.get("linear", {}), **overrides_from_args(args, _linear_config())}
        if spec.linear:
            # one threshold for every algorithm: --cost-threshold sets the linear learner's b as well
            given = overrides_from_args(args, LearnerConfig).get("cost_threshold")
            own = overrides_from_args(args, _linear_config()).get("cost_threshold")
            if given is not None and own is not None and given != own:
                raise ValueError(f"--cost-threshold {given:g} and --linear-cost-threshold {own:g} disagree: "
                                 "give one of them")
            if given is not None:
                linear_values["cost_threshold"] = given
            sections["linear"] = build(_linear_config(), linear_values)
            sections["learner"].cost_threshold = sections["linear"].cost_threshold   # config.json says one b̄
        elif linear_values:
            raise ValueError(f"{', '.join(linear_values)} only apply to dpdac-linear")
        if (sections["run"].task == "toy") != spec.linear:
            raise ValueError("the toy task (discrete actions) goes with --algo dpdac-linear, and only it")
        run = sections["run"]
        args.roles = [r.strip() for r in args.role.split(",") if r.strip()]
        if not args.roles or set(args.roles) - set(ROLES):
            raise ValueError(f"--role takes a comma list of {', '.join(ROLES)}, got {args.role!r}")
        args.agent_list = (parse_agent_ids(args.agent_ids, run.n_agents) if args.agent_ids
                           else list(range(run.n_agents)))
        args.faults = [parse_fault(f, run.n_agents) for f in args.fault]
        args.faults += random_schedule(args.random_faults, run.episodes, run.n_agents, run.seed)
        if args.faults and not spec.decentralized:
            raise ValueError("process faults need agent processes; the central baselines run one learner")
        if args.monitor is not None:
            args.monitor = claim_port(args.monitor)
        out = Path(run.out_dir)
        if args.resume is None and "env" in args.roles and (out / "metrics.csv").exists():
            raise ValueError(f"{out} already holds a run: continue it with --resume {out}, or choose another --out")
        sections["security"] = secure.configure(args, sections, previous, Swarm.names(
            args.roles, args.agent_list, central=not spec.decentralized))
    except ValueError as err:
        parser.error(str(err))
    return args, sections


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


def started_here(out: Path, has_env: bool) -> bool:
    """Whether this host's processes have played an episode (then a TLS failure is a link's, not the setup's)."""
    if has_env:
        return count_rows(out / "metrics.csv") > 0
    return any(count_rows(p) > 0 for p in out.glob("agent_*.csv"))


def _sigterm_as_interrupt(*_) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)   # stop the children too, as on Ctrl-C
    args, sections = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    run: RunConfig = sections["run"]
    out = Path(run.out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    run.out_dir = str(out)
    if not run.resume:   # a fresh run: nothing of an earlier, unfinished one may leak into it
        for stale in [*out.glob("agent_*.csv"), *out.glob("central.csv"), out / "pids.json", out / "faults.csv"]:
            stale.unlink(missing_ok=True)
        for folder in ("checkpoints", "models"):
            shutil.rmtree(out / folder, ignore_errors=True)
    try:
        secure.make_certs(sections["security"], sections)
    except (ValueError, SystemExit) as err:
        log.error("run_swarm: cannot make the run's certificates: %s", err)
        return 1
    config = out / "config.json"
    write_config(config, sections)
    metrics = out / "metrics.csv"
    has_env = "env" in args.roles
    log.info("run %s: %s, %d agents on %s for %d episodes -> %s%s", run.run_id, sections["learner"].algo,
             run.n_agents, run.task, run.episodes, out, " (resumed)" if run.resume else "")
    started = time.monotonic()
    watch = secure.LogWatch(out) if sections["security"].mode == "tls" else None
    swarm = Swarm(out, config, args.roles, args.agent_list, central=not algo(sections["learner"].algo).decentralized,
                  watch=watch)
    monitor = None
    if args.monitor is not None:
        monitor = MonitorChild(out, run.run_id, sections["net"], args.monitor, swarm.env, str(ROOT))
        log.info("monitor: %s", monitor.url)
    faults_log = FaultLog(out)
    injector = FaultInjector(swarm, args.faults, faults_log)
    supervisor = Supervisor(swarm, faults_log, args.max_restarts, args.restart_backoff_s, args.restart_backoff_max_s)
    board = TensorBoardMirror(out)
    if not board.enabled:
        log.info("tensorboard is not installed: no event files, the CSV files only (pip install tensorboard)")
    board.start(every_s=5.0)
    status = 0
    failure = None
    last_print = last_write = 0.0
    try:
        while True:
            finished = (swarm.procs["env_server"].poll() == 0 and "env_server" not in swarm.down if has_env
                        else all(p.poll() == 0 for p in swarm.procs.values()))
            if not finished:
                failure = supervisor.poll(lambda: count_rows(metrics))
                if watch is not None and watch.fatal and not failure and not started_here(out, has_env):
                    failure = watch.fatal   # a certificate that cannot work: waiting out the start timeout won't help
                if failure:
                    status = 1
                    break
            if finished:
                for name in supervisor.waiting:
                    log.warning("%s was waiting for its restart when the run finished; it is not restarted", name)
                deadline = time.monotonic() + FINISH_GRACE_S + sections["net"].round_timeout_s
                while time.monotonic() < deadline and any(p.poll() is None for p in swarm.procs.values()):
                    time.sleep(0.1)
                # the run is complete; a child still closing its session is stopped, not counted as a failure
                for name, p in swarm.procs.items():
                    if p.poll() is None:
                        log.warning("%s had not exited %.0f s after the run finished; stopping it", name,
                                    FINISH_GRACE_S)
                        swarm.down.add(name)
                break
            if injector.pending or injector.timers:
                injector.poll(count_rows(metrics))
            if monitor is not None:
                monitor.check()
            if watch is not None and time.monotonic() - last_write > 5.0:
                watch.write(swarm.procs)    # the operator sees refusals while the run goes
                last_write = time.monotonic()
            if has_env and not args.quiet and time.monotonic() - last_print > 5.0:
                line = progress_line(metrics, run.episodes, started)
                if line:
                    log.info(line)
                last_print = time.monotonic()
            time.sleep(0.1)
    except KeyboardInterrupt:
        log.warning("interrupted: stopping every process (the env server first, once its episode has ended)")
        status = 130
    finally:
        swarm.stop(episode_first=status == 130)
        if monitor is not None:
            monitor.stop()
        board.close()
    if watch is not None:
        watch.close()
        log.info("%s (%s)", secure.summary(watch.write(swarm.procs, final=True)), watch.path)
    if status == 0:
        bad = swarm.failed()
        if bad:
            for name, rc in bad:
                log.error("%s %s. Last lines of its log:\n%s", name, how_it_ended(rc), swarm.tail(name))
            failure = f"{name} {how_it_ended(rc)} after the run finished"
            status = 1
    wall = time.monotonic() - started
    if metrics.exists() and has_env:
        plot = plot_run(metrics, out / "curves.png", cost_threshold(sections),
                        title=f"{sections['learner'].algo} on {run.task}, N={run.n_agents}, seed {run.seed}")
        line = progress_line(metrics, run.episodes, started)
        board_text = f"\ntensorboard --logdir {board.root}" if board.enabled else ""
        log.info("%s\nmetrics: %s\nplot:    %s\nlogs:    %s%s\nwall time %.1f s", line or "", metrics, plot,
                 out / "logs", board_text, wall)
    if failure:
        log.error("run failed: %s", failure)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
