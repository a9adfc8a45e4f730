"""Consensus round k as an agent node takes part in it: its round-k neighbours and weights from the topology service,
the exchange and mix of the parameters (``exchange.ParameterExchange``), the fault injections of a round, and the
digest sketch its ready reports carry (``ConsensusRounds``, a part of ``node.AgentNode``)."""
from __future__ import annotations

import numpy as np

from agent_node.exchange import ParameterExchange, RoundReport, poisoned
from swarm_consensus.sketch import Sketch
from swarm_proto import keys
from swarm_proto.messages import Neighbours, ProtocolError, Reject, check_index, decode


class ConsensusRounds:
    """The consensus side of ``AgentNode``: uses its ``link``, ``learner``, ``cfg``, ``net``, ``run``, ``agent``,
    ``shapes``, ``counters``, ``rejects``, ``lambda_max`` and ``ask``."""

    def digest(self) -> np.ndarray:
        """A fixed linear sketch of the consensus vectors (the same for every agent): the monitor's view."""
        if self.learner is None:
            return np.zeros(1, np.float32)
        # the vectors the last round loaded (or kept) are the learner's until it trains again: no second flatten
        vectors = self._vectors_now if self._vectors_now is not None else self.learner.consensus_vectors()
        flat = np.concatenate([v for _, v in sorted(vectors.items())])
        if self._sketch is None:
            self._sketch = Sketch(len(flat), self.cfg.digest_size)
        return self._sketch(flat)

    # --- topology -------------------------------------------------------------------------------------
    def neighbours(self, round_k: int) -> Neighbours | None:
        def parse(b: bytes) -> Neighbours:
            msg = decode(b, Neighbours, self.rid, "topology")
            if msg.round != round_k or msg.agent != self.agent or len(msg.weights) != len(msg.neighbours):
                raise ProtocolError(Reject.FIELD, "neighbour reply for another round/agent or with bad weights")
            for j in msg.neighbours:
                check_index(j, self.run.n_agents, "neighbour")
            return msg
        return self.ask(keys.topology_round(self.rid, round_k, self.agent), ("topology", round_k), parse,
                        self.net.topology_timeout_s)

    def prefetch_neighbours(self, round_k: int) -> None:
        """Ask the topology service for round k's neighbours now (at the start of episode k), so that the answer
        is here when the round begins; ``neighbours(k)`` reads it, or asks again if it did not come."""
        self.link.get(keys.topology_round(self.rid, round_k, self.agent), ("topology", round_k),
                      self.net.topology_timeout_s)

    # --- consensus ------------------------------------------------------------------------------------
    def _dropped_in_transport(self, j: int, round_k: int) -> bool:
        """Fault injection (``transport_loss``): discard j's parameters, as a lossy link would."""
        p = self.net.transport_loss
        return p > 0 and np.random.default_rng([self.run.seed, round_k, self.agent, j, 77]).random() < p

    def _poisoned(self, own: dict[str, np.ndarray], round_k: int) -> dict[str, np.ndarray] | None:
        """Red-team fault injection (``poison_agents``): what this agent serves in round k, if it plays compromised."""
        if self.agent not in self.net.poison_agents:
            return None
        return poisoned(own, self.lambda_max, self.net.poison_scale,
                        np.random.default_rng([self.run.seed, round_k, self.agent, 911]))

    def consensus_round(self, round_k: int) -> RoundReport:
        """Round k: push our (ω^r, ω^c, θ, λ) to the round-k neighbours, collect theirs, mix with weights (52); a
        failed link's weight goes to self (``exchange``)."""
        link = self.link
        topo = self.neighbours(round_k)
        if topo is None:
            self.rejects.add(ProtocolError(Reject.TIMEOUT, f"no topology for round {round_k}"))
            nbrs, weights, self_w = [], {}, 1.0
        else:
            nbrs = list(topo.neighbours)
            weights = {j: float(w) for j, w in zip(nbrs, topo.weights)}
            self_w = topo.self_weight
        own = self.learner.consensus_vectors()
        ex = ParameterExchange(
            round_k=round_k, agent=self.agent, run_id=self.rid, neighbours=nbrs, weights=weights, self_weight=self_w,
            own=own, shapes=self.shapes["vectors"], max_norm=self.cfg.max_param_norm,
            symmetric=self.net.symmetric_links, lambda_max=self.lambda_max, alive=link.alive_agents, rejects=self.rejects,
            send_params=link.put_params, send_verdict=link.put_verdict,
            dropped_in_transport=lambda j: self._dropped_in_transport(j, round_k),
            max_distance=self.cfg.max_param_distance, serve=self._poisoned(own, round_k))
        ex.start()
        link.begin_round(ex)
        try:
            link.wait_for(lambda: True if ex.arrived() else None, self.net.round_timeout_s, f"round {round_k}")
            ex.give_up()
            link.wait_for(lambda: True if ex.verdicts_in() else None, self.net.verdict_grace_s,
                          f"verdicts of round {round_k}")
        finally:
            link.end_round()
        mixed, report = ex.finish(clip=self.cfg.robust_clip)
        if report.missing:
            self.rejects.add(ProtocolError(Reject.TIMEOUT, f"round {round_k}: no link with {report.missing}"))
        if report.received_from:   # with no link the mix is x_i itself: nothing to load
            self.learner.load_consensus_vectors(mixed)
        self._vectors_now = mixed if report.received_from else ex.own
        self.counters["params_sent"] += len(report.sent_to)
        self.counters["params_received"] += len(report.received_from)
        self.counters["params_failed"] += len(report.missing)
        self.counters["params_dropped"] += report.dropped_in_transport
        self.counters["links_dropped_by_peer"] += report.dropped_by_peer
        self.counters["rounds"] += 1
        return report
