"""Topology service: answers, for every consensus round k, each agent's neighbours and Metropolis weights.

Graphs come from the pure ``sample_graph(n, k, seed)``, so a restarted service answers exactly as before.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from swarm_proto import keys
from swarm_proto.config import RunConfig, read_section
from swarm_proto.messages import Control, Neighbours, ProtocolError, Reject, RejectCounter, decode, encode
from swarm_proto.net import NetConfig
from swarm_transport import Inbox, exit_process, open_session
from swarm_transport.stats import StatsPublisher
from swarm_consensus.graph import metropolis_weights, neighbours_of, sample_graph
from topology.config import TopologyConfig

log = logging.getLogger("topology")
MONITOR_EVERY_S = 2.0   # how often the service's counters go to the monitor key (it has no episodes of its own)


class GraphCache:
    """G_k and W_k for recent rounds (every agent asks about the same few rounds)."""

    def __init__(self, run: RunConfig, topo: TopologyConfig, size: int = 16):
        self.run, self.topo, self.size = run, topo, size
        self._cache: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    def get(self, round_k: int) -> tuple[np.ndarray, np.ndarray]:
        if round_k not in self._cache:
            adj = sample_graph(self.run.n_agents, round_k, self.run.seed, self.topo.graph, self.topo.density,
                               self.topo.link_failure_rate)
            self._cache[round_k] = (adj, metropolis_weights(adj))
            while len(self._cache) > self.size:
                self._cache.popitem(last=False)
        return self._cache[round_k]


def serve(run: RunConfig, net: NetConfig, topo: TopologyConfig) -> int:
    graphs = GraphCache(run, topo)
    rejects = RejectCounter("topology")
    inbox = Inbox()
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    session = open_session(net, name="topology")
    decls = []
    answered = 0
    latest_round = -1
    told_at = 0.0
    try:
        decls.append(session.declare_queryable(keys.topology_all(run.run_id), inbox.callback("query")))
        decls.append(session.declare_subscriber(keys.topology_control(run.run_id), inbox.callback("control")))
        decls.append(session.liveliness().declare_token(keys.alive(run.run_id, "topology")))
        monitor = StatsPublisher(session, keys.monitor(run.run_id, "topology"), run.run_id, "topology")
        decls.append(monitor)
        log.info("topology service up (pid %d): %s graph, density %.2f, N=%d", os.getpid(), topo.graph, topo.density, run.n_agents)
        while not stopping:
            if time.monotonic() - told_at >= MONITOR_EVERY_S:
                told_at = time.monotonic()
                monitor.put(min(max(latest_round, 0), run.episodes), {"answered": answered, **rejects.as_dict()})
            item = inbox.get(0.5)
            if item is None:
                continue
            tag, obj = item
            if tag == "control":
                try:
                    msg = decode(obj.payload.to_bytes(), Control, run.run_id, "env")
                except ProtocolError as err:
                    rejects.add(err, str(obj.key_expr))
                    continue
                if msg.command == "stop":
                    break
                continue
            query = obj
            try:
                round_k, agent = keys.parse_topology_key(run.run_id, str(query.key_expr))
                if agent >= run.n_agents:
                    raise ValueError(f"agent {agent} >= N={run.n_agents}")
            except ValueError as err:
                rejects.add(ProtocolError(Reject.FIELD, str(err)), str(query.key_expr))
                query.reply_err(str(err))
                query.drop()
                continue
            adj, w = graphs.get(round_k)
            nbrs, weights, self_w = neighbours_of(adj, w, agent)
            reply = Neighbours(round=round_k, agent=agent, neighbours=nbrs, weights=weights, self_weight=self_w)
            query.reply(str(query.key_expr), encode(reply, run.run_id, "topology"))
            query.drop()  # sends the final reply now, not when the object happens to be collected
            answered += 1
            latest_round = max(latest_round, round_k)   # (a forged query may name any round: clamped when told)
    finally:
        for d in decls:
            d.undeclare()
        session.close()
    log.info("topology service done: %d answers, rejects %s", answered, dict(rejects.counts))
    out = Path(run.out_dir)
    if out.is_dir():
        (out / "topology.json").write_text(json.dumps({"pid": os.getpid(), "answered": answered,
                                                       "rejects": rejects.as_dict()}, indent=2, sort_keys=True))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m topology", description=__doc__)
    parser.add_argument("--config", required=True, type=Path, help="the run's config.json")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s topology %(levelname)s %(message)s")
    run = read_section(args.config, "run", RunConfig)
    net = read_section(args.config, "net", NetConfig)
    topo = read_section(args.config, "topology", TopologyConfig)
    return serve(run, net, topo)


if __name__ == "__main__":
    exit_process(main())
