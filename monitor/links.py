"""What happened on each link of one consensus round, from the agents' own reports (pure: arrays and dicts).

G_k and its Metropolis weights (52) are the topology service's pure functions of the run's settings, so the
monitor recomputes them rather than asking; the graph drawn before link-failure injection tells which links the
injection removed. Without the settings (the env server has not answered yet), G_k is what the agents named as
their neighbours.

Status of a link i–j of round k:
- ``mixed``: both ends mixed the other's parameters;
- ``one_way``: one end mixed, the other did not (only without symmetric links);
- ``dropped_by_peer``: one end got the other's parameters but the link was not mixed (the other end did not get
  its own, or said so too late), so the end that got them dropped it;
- ``failed``: neither end got the other's parameters (timeout, loss, a dead or absent agent);
- ``injected``: removed from G_k by ``--link-failure-rate`` before the round.
"""
from __future__ import annotations

import numpy as np

from swarm_consensus.graph import metropolis_weights, sample_graph

STATUSES = ("mixed", "one_way", "dropped_by_peer", "failed", "injected")


def graphs(n: int, round_k: int, settings: dict | None, rows: dict[int, dict]) -> tuple[np.ndarray, np.ndarray]:
    """(G_k, G_k before link-failure injection) as boolean adjacency matrices."""
    topo = (settings or {}).get("topology")
    seed = (settings or {}).get("run", {}).get("seed")
    if isinstance(topo, dict) and isinstance(seed, int):
        try:
            mode, density = topo.get("graph", "random"), float(topo.get("density", 0.4))
            rate = float(topo.get("link_failure_rate", 0.0))
            adj = sample_graph(n, round_k, seed, mode, density, rate)
            return adj, (sample_graph(n, round_k, seed, mode, density, 0.0) if rate > 0 else adj)
        except (TypeError, ValueError):
            pass
    adj = np.zeros((n, n), bool)
    for i, row in rows.items():
        for j in row.get("neighbours", ()):
            if 0 <= i < n and 0 <= j < n and i != j:
                adj[i, j] = adj[j, i] = True
    return adj, adj


def round_links(n: int, round_k: int, rows: dict[int, dict], settings: dict | None = None) -> dict:
    """The round's nodes and links, each link with its status and Metropolis weight w(i,j).

    ``rows``: agent -> {"arrived": [...], "received_from": [...], "self_weight": float} of round ``round_k``."""
    adj, before = graphs(n, round_k, settings, rows)
    weights = metropolis_weights(adj)
    links = []
    for i, j in zip(*np.nonzero(np.triu(adj | before, 1))):
        i, j = int(i), int(j)
        if not adj[i, j]:
            links.append({"source": i, "target": j, "status": "injected", "weight": 0.0})
            continue
        ri, rj = rows.get(i, {}), rows.get(j, {})
        mixed_i, mixed_j = j in ri.get("received_from", ()), i in rj.get("received_from", ())
        got_i, got_j = j in ri.get("arrived", ()), i in rj.get("arrived", ())
        if mixed_i and mixed_j:
            status = "mixed"
        elif mixed_i or mixed_j:
            status = "one_way"
        elif got_i or got_j:
            status = "dropped_by_peer"
        else:
            status = "failed"
        links.append({"source": i, "target": j, "status": status, "weight": float(weights[i, j])})
    nodes = [{"id": i, "reported": i in rows, "degree": int(adj[i].sum()), "w_self": float(weights[i, i]),
              "self_weight": rows[i].get("self_weight") if i in rows else None} for i in range(n)]
    return {"round": round_k, "nodes": nodes, "links": links}
