"""The per-process side of ``bench.rounds``: the workers of each method (``python -m bench.rounds --worker
...`` runs one) and what they share with the coordinator (the graph of round k, the start files and the
round schedule)."""
from __future__ import annotations

import json
import os
import selectors
import socket
import struct
import time
from pathlib import Path

import numpy as np


now = time.monotonic
STARTED = now()


# --- shared ------------------------------------------------------------------------------------------------
def load_vectors(path: Path, rank: int) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k.split("/", 1)[1]: z[k].copy() for k in z.files if k.split("/", 1)[0] == str(rank)}


def graph(spec: dict, k: int) -> np.ndarray:
    from swarm_consensus.graph import sample_graph
    return sample_graph(spec["n"], k, spec["seed"], "random", spec["density"])


def touch(path: Path, text: str = "") -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _wait_file(path: Path, timeout_s: float, idle=None) -> bool:
    end = now() + timeout_s
    while not path.exists():
        if now() > end:
            return False
        if idle:
            idle(0.02)
        else:
            time.sleep(0.02)
    return True


def _schedule(spec: dict, wd: Path, idle=None) -> float:
    if not _wait_file(wd / "start.json", spec["start_timeout_s"], idle):
        raise SystemExit("no start signal")
    return float(json.loads((wd / "start.json").read_text())["t0"])


def _sleep_until(t: float, idle=None) -> None:
    while True:
        left = t - now()
        if left <= 0:
            return
        if idle:
            idle(min(left, 0.05))
        else:
            time.sleep(left)


# --- workers -----------------------------------------------------------------------------------------------
def worker_tcp(spec: dict, rank: int, wd: Path, arithmetic: bool = False) -> None:
    """Raw TCP transport of the encoded Params; with ``arithmetic`` also what a node computes around it: encode
    its own message, decode + shape/norm checks of each neighbour's, the Metropolis mix (Zenoh, the topology
    service and the verdicts left out)."""
    from swarm_consensus.mixing import mix
    from swarm_proto.messages import Params, decode, encode
    from swarm_consensus.graph import metropolis_weights, neighbours_of
    n = spec["n"]
    vectors = load_vectors(wd / "vectors.npz", rank)
    payload = encode(Params(round=0, tensors=vectors), spec["run_id"], rank)
    frame = struct.pack("<Q", len(payload)) + payload
    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    lst.listen(n)
    touch(wd / f"port_{rank}", str(lst.getsockname()[1]))
    for j in range(n):
        _wait_file(wd / f"port_{j}", spec["start_timeout_s"])
    socks: dict[int, socket.socket] = {}
    for j in range(rank):
        s = socket.create_connection(("127.0.0.1", int((wd / f"port_{j}").read_text())))
        s.sendall(struct.pack("<I", rank))
        socks[j] = s
    for _ in range(n - 1 - rank):
        conn, _ = lst.accept()
        j = struct.unpack("<I", _recv_exact(conn, 4))[0]
        socks[j] = conn
    for s in socks.values():
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
    touch(wd / f"ready_{rank}")
    t0 = _schedule(spec, wd)
    records = []
    sel = selectors.DefaultSelector()
    for k in range(spec["rounds"]):
        adj = graph(spec, k)
        nbrs = [int(j) for j in np.flatnonzero(adj[rank])]
        sched = t0 + k * spec["period_s"]
        _sleep_until(sched)
        start = now()
        if arithmetic:
            payload = encode(Params(round=k, tensors=vectors), spec["run_id"], rank)
            frame = struct.pack("<Q", len(payload)) + payload
        out = {j: 0 for j in nbrs}
        head = {j: bytearray() for j in nbrs}
        body: dict[int, bytearray] = {}
        got = {j: 0 for j in nbrs}
        done_in: set[int] = set()
        mv = memoryview(frame)
        for j in nbrs:
            sel.register(socks[j], selectors.EVENT_READ | selectors.EVENT_WRITE, j)
        while len(done_in) < len(nbrs) or any(out[j] < len(frame) for j in nbrs):
            for key, events in sel.select(timeout=1.0):
                j, s = key.data, key.fileobj
                if events & selectors.EVENT_WRITE and out[j] < len(frame):
                    try:
                        out[j] += s.send(mv[out[j]:out[j] + (1 << 20)])
                    except BlockingIOError:
                        pass
                if events & selectors.EVENT_READ and j not in done_in:
                    try:
                        if len(head[j]) < 8:
                            head[j] += s.recv(8 - len(head[j]))
                            if len(head[j]) == 8:
                                body[j] = bytearray(struct.unpack("<Q", head[j])[0])
                        else:
                            got[j] += s.recv_into(memoryview(body[j])[got[j]:])
                    except BlockingIOError:
                        pass
                    if j in body and got[j] == len(body[j]):
                        done_in.add(j)
                want = (selectors.EVENT_READ if j not in done_in else 0) | (
                    selectors.EVENT_WRITE if out[j] < len(frame) else 0)
                if want == 0:
                    sel.unregister(s)
                elif want != key.events:
                    sel.modify(s, want, j)
        if arithmetic:
            got_vectors = {}
            for j in nbrs:
                msg = decode(bytes(body[j]), Params, spec["run_id"], j)
                for name, arr in msg.tensors.items():
                    if arr.shape != vectors[name].shape or not np.isfinite(np.linalg.norm(arr)):
                        raise ValueError(f"bad {name} from {j}")
                got_vectors[j] = msg.tensors
            _, wts, self_w = neighbours_of(adj, metropolis_weights(adj), rank)
            vectors, _ = mix(vectors, got_vectors, dict(zip(nbrs, wts.tolist())), self_w)
        end = now()
        records.append({"k": k, "sched": sched, "start": start, "end": end, "neighbours": nbrs,
                        "received_from": sorted(done_in), "bytes_sent": len(payload) * len(nbrs),
                        "payload_bytes": len(payload)})
    touch(wd / f"result_{rank}.json", json.dumps({"rank": rank, "records": records}))
    _wait_file(wd / "done", spec["start_timeout_s"])
    for s in socks.values():
        s.close()
    lst.close()


def _recv_exact(s: socket.socket, size: int) -> bytes:
    buf = b""
    while len(buf) < size:
        chunk = s.recv(size - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return buf


def worker_gloo(spec: dict, rank: int, wd: Path) -> None:
    from datetime import timedelta

    import torch
    import torch.distributed as dist
    torch.set_num_threads(1)
    n = spec["n"]
    vectors = load_vectors(wd / "vectors.npz", rank)
    names = sorted(vectors)
    tensors = [torch.from_numpy(vectors[g]) for g in names]
    bufs = {j: [torch.empty_like(t) for t in tensors] for j in range(n) if j != rank}
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{spec['port']}", rank=rank, world_size=n,
                            timeout=timedelta(seconds=spec["start_timeout_s"]))
    dist.barrier()
    touch(wd / f"ready_{rank}")
    t0 = _schedule(spec, wd)
    records = []
    nbytes = sum(t.numel() * t.element_size() for t in tensors)
    for k in range(spec["rounds"]):
        nbrs = [int(j) for j in np.flatnonzero(graph(spec, k)[rank])]
        sched = t0 + k * spec["period_s"]
        _sleep_until(sched)
        start = now()
        reqs = []
        for j in nbrs:
            for g, t in enumerate(tensors):
                reqs.append(dist.isend(t, dst=j, tag=g))
                reqs.append(dist.irecv(bufs[j][g], src=j, tag=g))
        for r in reqs:
            r.wait()
        end = now()
        records.append({"k": k, "sched": sched, "start": start, "end": end, "neighbours": nbrs,
                        "received_from": nbrs, "bytes_sent": nbytes * len(nbrs), "payload_bytes": nbytes})
    touch(wd / f"result_{rank}.json", json.dumps({"rank": rank, "records": records}))
    _wait_file(wd / "done", spec["start_timeout_s"])
    dist.barrier()
    dist.destroy_process_group()


def _zenoh_setup(spec: dict, wd: Path):
    from agent_node.config import LearnerConfig
    from swarm_proto.config import RunConfig
    from swarm_proto.net import NetConfig
    run = RunConfig(run_id=spec["run_id"], task=spec["task"], n_agents=spec["n"], episodes=spec["rounds"] + 1,
                    seed=spec["seed"], out_dir=str(wd / "run"))
    net = NetConfig(rendezvous=f"tcp/127.0.0.1:{spec['port']}", shared_memory="shm_off" not in spec.get("levers", ""))
    cfg = LearnerConfig(hidden=spec["hidden"]).resolved(spec["task"])
    return run, net, cfg


def worker_hub(spec: dict, wd: Path) -> None:
    """The rendezvous (the env server's role in a run): one Zenoh session that listens."""
    from swarm_transport import open_session
    _, net, _ = _zenoh_setup(spec, wd)
    session = open_session(net, name="env_server", is_rendezvous=True)
    try:
        touch(wd / "ready_hub")
        _wait_file(wd / "done", spec["start_timeout_s"] + spec["rounds"] * spec["period_s"] + 60)
        time.sleep(0.5)
    finally:
        session.close()


def worker_zenoh(spec: dict, rank: int, wd: Path) -> None:
    from agent_node.link import AgentLink
    from agent_node.node import AgentNode
    from launch.common import one_thread
    from swarm_proto.messages import Ack
    from swarm_transport import open_session
    one_thread()
    import agent_node.exchange as exchange_module
    run, net, cfg = _zenoh_setup(spec, wd)
    n = spec["n"]
    marks = {"started": STARTED, "imported": now()}
    node = AgentNode(run, net, cfg, rank)
    session = open_session(net, name=f"agent_{rank}", agent=rank)
    marks["session"] = now()
    link = None
    try:
        node.link = link = AgentLink(session, run_id=run.run_id, n_agents=n, agent=rank, acting_for=[rank],
                                     decentralized=True, rejects=node.rejects, shared_memory=net.shared_memory)
        node.build(Ack(episode=0, n_agents=n, obs_dim=spec["obs_dim"], act_dim=spec["act_dim"]))
        marks["built"] = now()
        link.announce()
        link.wait_for(lambda: True if len(link.alive_agents) == n else None, spec["start_timeout_s"], "peers")
        if len(link.alive_agents) != n:
            raise SystemExit(f"agent {rank} sees only {sorted(link.alive_agents)}")
        marks["peers"] = now()
        phases = _time_round_phases(node, exchange_module)
        touch(wd / f"ready_{rank}")
        t0 = _schedule(spec, wd, idle=link.pump)
        records = []
        for k in range(spec["rounds"]):
            sched = t0 + k * spec["period_s"]
            node.prefetch_neighbours(k)   # as in a run, at the start of the episode the round ends
            _sleep_until(sched, idle=link.pump)
            start = now()
            link.current_episode = k
            report = node.consensus_round(k)
            end = now()
            payload_bytes = phases["payload_bytes"]
            records.append({"k": k, "sched": sched, "start": start, "end": end, "seconds": report.seconds,
                            "phases": _phase_split(phases, start, end),
                            "neighbours": report.neighbours, "received_from": report.received_from,
                            "missing": report.missing, "bytes_sent": payload_bytes * len(report.sent_to),
                            "payload_bytes": payload_bytes})
        touch(wd / f"result_{rank}.json", json.dumps({"rank": rank, "records": records, "setup": marks,
                                                        "rejects": dict(node.rejects.counts)}))
        _wait_file(wd / "done", spec["start_timeout_s"], idle=link.pump)
        end = now() + 0.3
        while now() < end:
            link.pump(0.05)
    finally:
        if link is not None:
            link.close()
        session.close()


def _time_round_phases(node, exchange_module) -> dict:
    """Wrap the steps of ``AgentNode.consensus_round`` on this instance to time them (the code is unchanged)."""
    marks: dict = {"topology": [], "serve": [], "params_ok": [], "verdict_sent": [], "mix": [], "load": [],
                   "payload_bytes": 0}

    def timed(name, fn):
        def wrapper(*a, **kw):
            t0 = now()
            out = fn(*a, **kw)
            marks[name].append((t0, now()))
            return out
        return wrapper
    node.neighbours = timed("topology", node.neighbours)
    cls = exchange_module.ParameterExchange
    start, check = cls.start, exchange_module.check_params
    put_params, put_verdict = node.link.put_params, node.link.put_verdict

    def counted_put(js, payload):
        marks["payload_bytes"] = len(payload)
        put_params(js, payload)
    node.link.put_params = counted_put
    node.link.put_verdict = timed("verdict_sent", put_verdict)
    cls.start = timed("serve", start)
    exchange_module.check_params = timed("params_ok", check)
    exchange_module.mix = timed("mix", exchange_module.mix)
    node.learner.load_consensus_vectors = timed("load", node.learner.load_consensus_vectors)
    return marks


def _phase_split(marks: dict, start: float, end: float) -> dict:
    """Split one round [start, end] into: topology get, encode+serve, waiting for the neighbours' parameters
    (decode and checks included), waiting for their verdicts, mix, load into the networks."""
    def within(name):
        return [(a, b) for a, b in marks[name] if start <= a <= end]
    topo, serve, ok, mix, load = (within(k) for k in ("topology", "serve", "params_ok", "mix", "load"))
    t_topo = topo[-1][1] if topo else start
    t_serve = serve[-1][1] if serve else t_topo
    t_params = max([b for _, b in ok], default=t_serve)
    t_mix0 = mix[-1][0] if mix else end
    out = {"topology": t_topo - start, "serve_encode": t_serve - t_topo, "fetch_params": max(0.0, t_params - t_serve),
           "verdicts": max(0.0, t_mix0 - max(t_params, t_serve)),
           "mix": sum(b - a for a, b in mix), "load": sum(b - a for a, b in load),
           "check_decode": sum(b - a for a, b in ok)}
    for name in marks:
        if isinstance(marks[name], list):
            marks[name] = [m for m in marks[name] if m[0] > end]
    return out
