"""One consensus round of one agent, as an object that lives for that round only (like hivemind's AllReduceRunner).

Round k (DESIGN section 2, step 4; Algorithm 1 lines 20-31): the agent pushes its (ω^r, ω^c, θ, λ) to each
round-k neighbour's own key, collects theirs as they arrive, and mixes x_i ← Σ_j w(i,j) x_j with the Metropolis
weights (52). A neighbour whose parameters did not come in time, or came invalid, is a failed link: its weight
goes to w(i,i), so the row stays stochastic.

Symmetric links (``symmetric``): a link is mixed only if both ends got each other's parameters, so both drop a
failed link alike and the network average is preserved (NOTES-zenoh.md). Each end tells the other what it got
with one small Verdict per link direction; a push that arrives proves nothing about the other direction, so this
is the fewest messages that let both ends decide alike without waiting out a timeout.

No Zenoh here: the node hands in ``send_params(neighbours, payload)`` and ``send_verdict(j, round, got)`` and
feeds arrivals with ``offer`` and ``on_verdict``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from swarm_consensus.mixing import mix
from swarm_proto.messages import Params, ProtocolError, Reject, RejectCounter, check_shape, encode


LAMBDA_ROUNDING = 1e-5   # relative slack above λ_max for float32 rounding of mixed values


@dataclass
class RoundReport:
    """What one round did, for the agent's CSV row."""

    round: int = -1
    neighbours: list = field(default_factory=list)
    sent_to: list = field(default_factory=list)
    received_from: list = field(default_factory=list)
    arrived: list = field(default_factory=list)     # whose parameters came (before links the peer dropped went)
    missing: list = field(default_factory=list)
    self_weight: float = 1.0
    seconds: float = 0.0
    dropped_in_transport: int = 0
    dropped_by_peer: int = 0


def check_params(params: Params, round_k: int, shapes: dict[str, tuple], max_norm: float,
                 lambda_max: float = float("inf"), own: dict[str, np.ndarray] | None = None,
                 max_distance: float = 0.0) -> dict[str, np.ndarray]:
    """A neighbour's round-k parameters: the right round, groups, shapes, dtype, a sane norm and λ in
    [0, λ_max] (the set Γ_λ projects onto: no honest agent holds another λ), or ProtocolError. With
    ``max_distance`` d > 0, each group must also lie within d max(‖x_i‖, 1) of our own x_i (``own``)."""
    if params.round != round_k:
        raise ProtocolError(Reject.STALE if params.round < round_k else Reject.FIELD, f"round {params.round}")
    if set(params.tensors) != set(shapes):
        raise ProtocolError(Reject.FIELD, f"parameter groups {sorted(params.tensors)}")
    for name, arr in params.tensors.items():
        check_shape(arr, shapes[name], name)
    lam = params.tensors.get("lambda")
    # (a mix of values in [0, λ_max] stays there, but float32 rounding can put it a few ulps above λ_max)
    if lam is not None and not all(0.0 <= float(v) <= lambda_max * (1 + LAMBDA_ROUNDING) for v in lam):
        raise ProtocolError(Reject.RANGE, f"λ = {lam.tolist()} outside [0, {lambda_max:g}]")
    for name, arr in params.tensors.items():
        norm = float(np.linalg.norm(arr))
        if norm > max_norm:
            raise ProtocolError(Reject.NORM, f"{name} has norm {norm:.3g} > {max_norm:g}")
    if max_distance > 0 and own is not None:
        for name, arr in params.tensors.items():
            mine = own[name]
            bound = max_distance * max(float(np.linalg.norm(mine)), 1.0)
            dist = float(np.linalg.norm(arr - mine))
            if dist > bound:
                raise ProtocolError(Reject.FAR, f"{name} is {dist:.3g} from ours (> {bound:.3g})")
    return params.tensors


def poisoned(own: dict[str, np.ndarray], lambda_max: float, scale: float,
             rng: np.random.Generator) -> dict[str, np.ndarray]:
    """What a compromised agent serves, within every check a receiver makes by default (red-team fault injection,
    ``--poison-agents``): λ = λ_max, the edge of Γ_λ, and every other group x moved to x + scale max(‖x‖, 1) u,
    u a random unit direction."""
    out = {}
    for name, x in own.items():
        if name == "lambda":
            out[name] = np.full_like(x, lambda_max)
            continue
        u = rng.standard_normal(x.shape)
        u *= scale * max(float(np.linalg.norm(x)), 1.0) / float(np.linalg.norm(u))
        out[name] = (x + u).astype(x.dtype)
    return out


class ParameterExchange:
    def __init__(self, *, round_k: int, agent: int, run_id: str, neighbours: list[int], weights: dict[int, float],
                 self_weight: float, own: dict[str, np.ndarray], shapes: dict[str, tuple], max_norm: float,
                 symmetric: bool, lambda_max: float = float("inf"), alive: set[int], rejects: RejectCounter,
                 send_params: Callable[[list[int], bytes], None], send_verdict: Callable[[int, int, bool], None],
                 dropped_in_transport: Callable[[int], bool] = lambda j: False, max_distance: float = 0.0,
                 serve: dict[str, np.ndarray] | None = None):
        self.round, self.agent, self.rid = round_k, agent, run_id
        self.neighbours, self.weights, self.self_weight = list(neighbours), dict(weights), self_weight
        self.own, self.shapes, self.max_norm, self.symmetric = own, shapes, max_norm, symmetric
        self.lambda_max, self.max_distance = lambda_max, max_distance
        self.serve = own if serve is None else serve   # what we push: our own vectors, unless red-team poisoned
        self.rejects = rejects
        self._send_params, self._send_verdict, self._dropped = send_params, send_verdict, dropped_in_transport
        # a neighbour known to be gone is a failed link at once (it mixes nothing this round either)
        self.pending = {j for j in self.neighbours if j in alive}
        self.alive = alive   # the link's live set, kept current by liveliness: a dead neighbour's verdict never comes
        self.received: dict[int, dict[str, np.ndarray]] = {}
        self.verdicts: dict[int, bool] = {}
        self.told: set[int] = set()
        self.report = RoundReport(round=round_k, neighbours=list(self.neighbours))
        self._start = time.monotonic()

    def start(self) -> None:
        """Push our parameters to every live round-k neighbour (encoded once)."""
        if not self.pending:
            return
        self.report.sent_to = sorted(self.pending)
        self._send_params(self.report.sent_to, encode(Params(round=self.round, tensors=self.serve), self.rid, self.agent))

    # --- arrivals --------------------------------------------------------------------------------------
    def offer(self, sender: int, params: Params) -> None:
        """Neighbour ``sender``'s round-k parameters (decoded, sender checked); ProtocolError if unusable."""
        if sender not in self.neighbours:
            raise ProtocolError(Reject.NOT_NEIGHBOUR, f"agent {sender} in round {self.round}")
        if sender in self.received or sender in self.told:
            raise ProtocolError(Reject.DUPLICATE, f"parameters of round {self.round} from {sender}")
        tensors = check_params(params, self.round, self.shapes, self.max_norm, self.lambda_max, self.own,
                               self.max_distance)
        self.pending.discard(sender)
        if self._dropped(sender):
            self.report.dropped_in_transport += 1
            return
        self.received[sender] = tensors
        if self.symmetric:
            self._tell(sender, True)

    def on_verdict(self, sender: int, got: bool) -> None:
        if sender not in self.neighbours:
            raise ProtocolError(Reject.NOT_NEIGHBOUR, f"verdict of agent {sender} in round {self.round}")
        if sender in self.verdicts:
            raise ProtocolError(Reject.DUPLICATE, f"verdict of round {self.round} from {sender}")
        self.verdicts[sender] = got
        if not got:
            self.pending.discard(sender)   # it gave up on our link: stop waiting for it

    def gone(self, j: int) -> None:
        """Neighbour ``j``'s liveliness token went away (the link has taken it out of ``alive``): stop waiting for
        its parameters, and for its verdict if they came; an unconfirmed link is dropped at ``finish``."""
        self.pending.discard(j)

    def _tell(self, j: int, got: bool) -> None:
        self._send_verdict(j, self.round, got)
        self.told.add(j)

    # --- progress -------------------------------------------------------------------------------------
    def arrived(self) -> bool:
        """Every live neighbour's parameters are in, or it gave up on us, and every verdict we need is in."""
        return not self.pending and self.verdicts_in()

    def verdicts_in(self) -> bool:
        return not self.symmetric or all(j in self.verdicts or j not in self.alive for j in self.received)

    def give_up(self) -> None:
        """The round timeout passed: tell each neighbour we did not hear from that its link failed."""
        self.pending.clear()
        if self.symmetric:
            for j in self.neighbours:
                if j not in self.received and j not in self.told:
                    self._tell(j, False)

    def finish(self, clip: float = 0.0) -> tuple[dict[str, np.ndarray], RoundReport]:
        """The mixed vectors and the report. With symmetric links a link whose other end did not confirm is dropped
        here, both ways."""
        self.report.arrived = sorted(self.received)
        if self.symmetric:
            for j in list(self.received):
                if self.verdicts.get(j) is not True:   # it did not get ours, or never said: drop both ways
                    del self.received[j]
                    self.report.dropped_by_peer += 1
        # neighbours in index order, whatever order they arrived in: the sum is then the same as in any other
        # implementation that adds them in that order (the in-process reference), to the last bit
        received = dict(sorted(self.received.items()))
        mixed, self.report.self_weight = mix(self.own, received, self.weights, self.self_weight, clip=clip)
        self.report.received_from = sorted(self.received)
        self.report.missing = sorted(set(self.neighbours) - set(self.received))
        self.report.seconds = time.monotonic() - self._start
        return mixed, self.report
