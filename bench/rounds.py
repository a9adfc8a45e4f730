"""One consensus round with the real parameter payloads on the real graph, three ways, among N processes:

* ``zenoh``: the system itself. Each worker is a real ``AgentNode`` (its own Zenoh session from
  ``swarm_transport.open_session``, its ``AgentLink`` mailbox, its liveliness token, its Learner at the
  benchmark's hidden size); the real topology service (``python -m topology``) answers the neighbour queries, and
  one process is the rendezvous. Every round is ``AgentNode.consensus_round(k)``: topology get, parameters pushed
  to the neighbours' inboxes, verdicts, the mix and the load into the networks.
* ``tcp``: the same bytes (the encoded ``Params`` message each node serves) pushed point-to-point over
  persistent loopback TCP connections, one frame each way per link of G_k; transport only.
* ``tcp_mix``: the same, plus the arithmetic a node does around the transport (encode its Params, decode and
  check each neighbour's, the Metropolis mix): the round a leaner runtime could reach on TCP;
* ``gloo``: ``torch.distributed`` (gloo) ``isend``/``irecv`` of the same tensors (one per parameter group) to
  and from each round-k neighbour.

All three use G_k = ``swarm_consensus.graph.sample_graph(N, k, seed, "random", density)``, and start round k at the
same scheduled instant in every process (``T0 + k * period``, CLOCK_MONOTONIC). A round's wall time is the
last process's end minus the scheduled start. Run by ``bench.run``; ``python -m bench.rounds --worker ...``
is the per-process entry.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from bench.common import ROOT, child_env
from bench.round_workers import touch, worker_gloo, worker_hub, worker_tcp, worker_zenoh
from launch import spawn
from launch.common import free_port, med, python, stats

now = time.monotonic
METHODS = ("zenoh", "tcp", "tcp_mix", "gloo")


# --- the payloads ------------------------------------------------------------------------------------------
def consensus_payloads(n: int, task: str, hidden: int, seed: int, out: Path) -> dict:
    """Every agent's real consensus vectors (Learner of agent i, seeded as the node seeds it), saved for the
    workers; returns the sizes."""
    from agent_node.config import LearnerConfig
    from agent_node.learner import Learner
    from launch.common import one_thread
    from swarm_tasks import make_env
    one_thread()
    env = make_env(task, n_agents=n)
    a0 = env.possible_agents[0]
    obs_dim = int(np.prod(env.observation_space(a0).shape))
    act_dim = int(np.prod(env.action_space(a0).shape))
    cfg = LearnerConfig(hidden=hidden).resolved(task)
    arrays = {}
    for i in range(n):
        learner = Learner(agent=i, n_agents=n, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg, episode_length=25,
                          seed=seed * 7919 + i)
        for name, v in learner.consensus_vectors().items():
            arrays[f"{i}/{name}"] = v
    np.savez(out, **arrays)
    sizes = {k.split("/", 1)[1]: int(v.size) for k, v in arrays.items() if k.startswith("0/")}
    return {"obs_dim": obs_dim, "act_dim": act_dim, "floats": sizes, "floats_total": sum(sizes.values())}


# --- coordinator ---------------------------------------------------------------------------------------------
def run_method(method: str, n: int, *, rounds: int, task: str, hidden: int, seed: int, density: float,
               workdir: Path, vectors: Path, sizes: dict, period_s: float | None = None,
               timeout_s: float = 240.0, levers: str = "", log=print) -> dict:
    wd = workdir / f"{method}{'_' + levers.replace(',', '_') if levers else ''}_n{n}"
    shutil.rmtree(wd, ignore_errors=True)
    (wd / "run").mkdir(parents=True)
    shutil.copy(vectors, wd / "vectors.npz")
    period_s = period_s or (0.3 + 0.02 * n)
    spec = {"method": method, "n": n, "rounds": rounds, "period_s": period_s, "task": task, "hidden": hidden,
            "seed": seed, "density": density, "obs_dim": sizes["obs_dim"], "act_dim": sizes["act_dim"],
            "port": free_port(), "run_id": "b" + uuid.uuid4().hex[:10], "start_timeout_s": timeout_s,
            "levers": levers}
    (wd / "spec.json").write_text(json.dumps(spec))
    env = child_env(GLOO_SOCKET_IFNAME="lo")
    procs: dict[str, spawn.Popen] = {}
    logs = []

    def child(name: str, args: list[str]) -> None:
        fh = open(wd / f"{name}.log", "w")
        logs.append(fh)
        procs[name] = spawn.start([python(), *args], log=fh, env=env, cwd=ROOT)

    def check(deadline: float, what: str) -> None:
        bad = [k for k, p in procs.items() if p.poll() not in (None, 0)]
        if bad:
            raise RuntimeError(f"{method} N={n}: {bad} failed while waiting for {what}: "
                               + (wd / f"{bad[0]}.log").read_text()[-1500:])
        if now() > deadline:
            raise RuntimeError(f"{method} N={n}: timed out waiting for {what}")

    started = now()
    try:
        if method == "zenoh":
            from agent_node.config import LearnerConfig
            from swarm_proto.config import RunConfig, write_config
            from swarm_proto.net import NetConfig
            from topology.config import TopologyConfig
            child("hub", ["-m", "bench.rounds", "--worker", "hub", "--dir", str(wd)])
            deadline = now() + timeout_s
            while not (wd / "ready_hub").exists():
                check(deadline, "the rendezvous")
                time.sleep(0.05)
            write_config(wd / "config.json", {
                "run": RunConfig(run_id=spec["run_id"], task=task, n_agents=n, episodes=rounds + 1, seed=seed,
                                 out_dir=str(wd / "run")),
                "net": NetConfig(rendezvous=f"tcp/127.0.0.1:{spec['port']}", shared_memory="shm_off" not in levers),
                "topology": TopologyConfig(graph="random", density=density),
                "learner": LearnerConfig(hidden=hidden).resolved(task)})
            child("topology", ["-m", "topology", "--config", str(wd / "config.json")])
        for i in range(n):
            child(f"rank{i}", ["-m", "bench.rounds", "--worker", method, "--rank", str(i), "--dir", str(wd)])
        deadline = now() + timeout_s
        while not all((wd / f"ready_{i}").exists() for i in range(n)):
            check(deadline, "the workers to be ready")
            time.sleep(0.05)
        setup_s = now() - started
        t0 = now() + 0.5
        touch(wd / "start.json", json.dumps({"t0": t0}))
        deadline = now() + 0.5 + rounds * period_s + timeout_s
        while not all((wd / f"result_{i}.json").exists() for i in range(n)):
            check(deadline, "the rounds")
            time.sleep(0.05)
        (wd / "done").write_text("")
        results = [json.loads((wd / f"result_{i}.json").read_text()) for i in range(n)]
    finally:
        (wd / "done").write_text("")
        end = now() + 20
        for name, p in procs.items():
            if name == "topology":
                continue
            spawn.reap(p, end - now())
        if "topology" in procs:
            spawn.stop(procs["topology"], 5)
        for fh in logs:
            fh.close()
    out = summarise(method, n, results, spec, setup_s)
    out["levers"] = levers
    return out


def summarise(method: str, n: int, results: list[dict], spec: dict, setup_s: float) -> dict:
    by_round: dict[int, list[dict]] = {}
    for res in results:
        for rec in res["records"]:
            by_round.setdefault(rec["k"], []).append(rec)
    walls, per_agent, late, bytes_round, links, missing = [], [], [], [], [], 0
    for k, recs in sorted(by_round.items()):
        sched = recs[0]["sched"]
        walls.append(max(r["end"] for r in recs) - sched)
        per_agent.extend(r["end"] - r["start"] for r in recs)
        late.append(max(r["start"] for r in recs) - sched)
        bytes_round.append(sum(r["bytes_sent"] for r in recs))
        links.append(sum(len(r["neighbours"]) for r in recs) // 2)
        missing += sum(len(set(r["neighbours"]) - set(r["received_from"])) for r in recs)
    skip = 1 if len(walls) > 3 else 0     # the first round warms caches and connections
    phases = {}
    recs_used = [r for res in results for r in res["records"] if r["k"] >= skip and "phases" in r]
    if recs_used:
        phases = {name: med([r["phases"][name] for r in recs_used]) for name in recs_used[0]["phases"]}
    setup = {}
    marks = [res["setup"] for res in results if "setup" in res]
    if marks:
        keys = list(marks[0])
        setup = {f"{b}_s": med([m[b] - m[a] for m in marks]) for a, b in zip(keys, keys[1:])}
    payload = results[0]["records"][0]["payload_bytes"] if results and results[0]["records"] else 0
    return {"method": method, "n": n, "rounds": len(walls), "rounds_used": len(walls) - skip,
            "period_s": spec["period_s"], "setup_s": round(setup_s, 2),
            "round_wall_s": stats(walls[skip:]), "per_agent_s": stats(per_agent[skip * n:]),
            "start_lateness_s": stats(late[skip:]), "payload_bytes": payload,
            "phases_median_s": phases, "worker_setup_s": setup,
            "bytes_per_round": med(bytes_round), "links_per_round": med(links), "links_failed": missing,
            "rejects": {k: v for res in results for k, v in res.get("rejects", {}).items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.rounds")
    ap.add_argument("--worker", required=True, choices=(*METHODS, "hub"))
    ap.add_argument("--rank", type=int, default=-1)
    ap.add_argument("--dir", type=Path, required=True)
    args = ap.parse_args(argv)
    spec = json.loads((args.dir / "spec.json").read_text())
    if args.worker == "hub":
        worker_hub(spec, args.dir)
    elif args.worker in ("tcp", "tcp_mix"):
        worker_tcp(spec, args.rank, args.dir, arithmetic=args.worker == "tcp_mix")
    elif args.worker == "gloo":
        worker_gloo(spec, args.rank, args.dir)
    else:
        worker_zenoh(spec, args.rank, args.dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
