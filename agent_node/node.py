"""Agent node: one OS process per agent, with its own replay buffer, networks, λ_i and α_i.

Each iteration (DESIGN section 2): act every step of an episode, store the transitions, do the gradient
step(s) of (13)-(16), then consensus round k = episode: ask the topology service for N_i(k) and the
weights (52), fetch each neighbour's parameters from its queryable (it answers round-k neighbours only),
mix, and report ready for the next episode. A neighbour whose parameters do not come in time, or come
invalid, is a failed link: its weight goes to self.
"""
from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import zenoh

from agent_node.algorithms import algo
from agent_node.config import LearnerConfig
from agent_node.consensus import Sketch, mix
from agent_node.learner import Learner
from agent_node.replay import EpisodeReplay
from swarm_proto import keys
from swarm_proto.config import RunConfig, read_section, settings_differences, shared_settings
from swarm_proto.messages import (Ack, Action, Control, Neighbours, Params, ProtocolError, Ready, Reject,
                                  RejectCounter, Reward, Step, Verdict, check_index, check_shape, decode, encode)
from swarm_proto.session import BLOCK, Deadline, Inbox, NetConfig, exit_process, open_session

log = logging.getLogger("agent")
OVERTAKEN = object()    # a later episode started while we waited for a step of this one
RETRY_S = 0.02          # pause before re-asking a queryable that was not (yet) reachable
MAX_HELD_QUERIES = 64   # parameter queries held for a future round, at most


ENV_RESTARTED = "env restarted"


class Stopped(Exception):
    """The run is over (stop command, SIGTERM) or a peer we cannot do without is gone."""


@dataclass
class RoundReport:
    neighbours: list = field(default_factory=list)
    received_from: list = field(default_factory=list)
    missing: list = field(default_factory=list)
    self_weight: float = 1.0
    seconds: float = 0.0


class AgentNode:
    def __init__(self, run: RunConfig, net: NetConfig, cfg: LearnerConfig, agent: int | None, linear_cfg=None,
                 settings: dict | None = None):
        """``agent`` None: the central learner, acting for every agent (masac, masac-lag). ``settings``: the run's
        shared settings (``shared_settings(config.json)``); the agent refuses a run whose env server has others."""
        self.run, self.net, self.cfg, self.linear_cfg = run, net, cfg, linear_cfg
        self.settings = settings
        self.spec = algo(cfg.algo)
        self.agent = -1 if agent is None else agent
        self.acting_for = list(range(run.n_agents)) if agent is None else [agent]
        self.name = "central" if agent is None else f"agent_{agent}"
        self.rid = run.run_id
        self.out = Path(run.out_dir)
        self.inbox = Inbox()
        self.rejects = RejectCounter(self.name)
        self.stopping = False
        self.rng = np.random.default_rng([run.seed, 1000 + self.agent + 1])
        self.steps: dict[tuple[int, int], Step] = {}
        self.rewards: dict[tuple[int, int, int], Reward] = {}   # (episode, t, agent)
        # Parameter serving: the round we answer for, its payload, who may have it, queries held for later.
        self.serving_round = -1
        self.serving_payload = b""
        self.serving_to: set[int] = set()
        self.held_queries: list[tuple[int, int, zenoh.Query]] = []
        self.sent_to: list[int] = []
        self.replies: dict[tuple[int, int], list] = {}   # (round, owner) -> [replies]; key present: get running
        self.gets_done: set[tuple[int, int]] = set()
        self.counters = {"params_sent": 0, "params_received": 0, "params_failed": 0, "params_dropped": 0,
                         "links_dropped_by_peer": 0, "steps_missed": 0, "episodes": 0, "gradient_steps": 0,
                         "rounds": 0, "rounds_skipped_answers": 0}
        self.verdicts: dict[tuple[int, int], bool] = {}   # (round, neighbour) -> did it get ours
        self.alive_agents: set[int] = set()
        self.env_tokens = 0    # env server liveliness tokens seen appear: one more is a (re)started env server
        self.env_tokens_at_ready = 0
        self.current_episode = 0
        self.learner = None
        self.replay: EpisodeReplay | None = None
        self.shapes: dict[str, tuple] = {}
        self.last_stats: dict[str, float] = {}
        self.resumed_from = -1
        self._sketch: Sketch | None = None

    # --- message pump --------------------------------------------------------------------------------------
    def pump(self, timeout_s: float) -> bool:
        """Handle at most one inbound event; False if none came within the timeout."""
        item = self.inbox.get(timeout_s)
        if item is None:
            return False
        tag, obj = item
        if tag == "reply":
            owner_round, reply = obj
            self.replies.setdefault(owner_round, []).append(reply)
            return True
        if tag == "get_done":
            self.gets_done.add(obj)
            return True
        if tag == "pquery":
            self._on_param_query(obj)
            return True
        key = str(obj.key_expr)
        if tag == "env_alive":
            if obj.kind == zenoh.SampleKind.PUT:
                self.env_tokens += 1
            return True
        if tag == "alive":
            try:
                j = keys.parse_alive_agent(self.rid, key)
            except ValueError:
                return True
            if j >= self.run.n_agents:
                self.rejects.add(ProtocolError(Reject.SENDER, f"liveliness of agent {j} >= N"), key)
            elif obj.kind == zenoh.SampleKind.PUT:
                self.alive_agents.add(j)
            else:
                self.alive_agents.discard(j)
            return True
        try:
            payload = obj.payload.to_bytes()
            if tag == "step":
                msg = decode(payload, Step, self.rid, "env")
                if msg.episode < self.current_episode:
                    raise ProtocolError(Reject.STALE, f"step of episode {msg.episode} < {self.current_episode}")
                if (msg.episode, msg.t) in self.steps:
                    raise ProtocolError(Reject.DUPLICATE, f"step {msg.episode}/{msg.t}")
                if self.shapes:
                    check_shape(msg.obs, (self.run.n_agents, self.shapes["obs_dim"]), "obs")
                self.steps[(msg.episode, msg.t)] = msg
            elif tag == "reward":
                try:
                    agent = keys.parse_agent_key(self.rid, key, "reward")
                except ValueError as err:
                    raise ProtocolError(Reject.SENDER, str(err)) from None
                msg = decode(payload, Reward, self.rid, "env")
                if msg.episode < self.current_episode:
                    raise ProtocolError(Reject.STALE, f"reward of episode {msg.episode} < {self.current_episode}")
                if (msg.episode, msg.t, agent) in self.rewards:
                    raise ProtocolError(Reject.DUPLICATE, f"reward {msg.episode}/{msg.t} of agent {agent}")
                self.rewards[(msg.episode, msg.t, agent)] = msg
            elif tag == "verdict":
                try:
                    _, sender = keys.parse_pair_key(self.rid, key, "verdict")
                except ValueError as err:
                    raise ProtocolError(Reject.SENDER, str(err)) from None
                check_index(sender, self.run.n_agents, "verdict sender")
                msg = decode(payload, Verdict, self.rid, sender)
                if msg.round < self.serving_round:
                    raise ProtocolError(Reject.STALE, f"verdict of round {msg.round} < {self.serving_round}")
                if (msg.round, sender) in self.verdicts:
                    raise ProtocolError(Reject.DUPLICATE, f"verdict of round {msg.round} from {sender}")
                self.verdicts[(msg.round, sender)] = msg.got
            elif tag == "control":
                msg = decode(payload, Control, self.rid, "env")
                if msg.command == "stop":
                    self.stopping = True
        except ProtocolError as err:
            self.rejects.add(err, key)
        return True

    def wait_for(self, ready, timeout_s: float, what: str):
        """Pump until ``ready()`` returns a value (not None) or the timeout passes (None)."""
        deadline = Deadline(timeout_s)
        while True:
            value = ready()
            if value is not None:
                return value
            if self.stopping:
                raise Stopped("stop requested")
            if deadline.expired():
                log.debug("timed out waiting for %s", what)
                return None
            self.pump(min(deadline.left(), 0.2))

    # --- queries we make ---------------------------------------------------------------------------------
    def _get(self, selector: str, tag_key, payload: bytes | None = None, timeout_s: float = 1.0) -> None:
        self.replies[tag_key] = []
        self.gets_done.discard(tag_key)
        put_reply = self.inbox.push("reply")
        put_done = self.inbox.push("get_done")
        handler = zenoh.handlers.Callback(lambda r: put_reply((tag_key, r)), lambda: put_done(tag_key),
                                          indirect=False)
        self.session.get(selector, handler, payload=payload, timeout=timeout_s, congestion_control=BLOCK)

    @staticmethod
    def read_spec(ack: Ack) -> Ack:
        """A spec reply whose settings are not a JSON map of sections is rejected like any malformed message."""
        if ack.settings:
            try:
                theirs = json.loads(ack.settings)
            except ValueError:
                theirs = None
            if not isinstance(theirs, dict) or not all(isinstance(v, dict) for v in theirs.values()):
                raise ProtocolError(Reject.FIELD, "field 'settings' is not a JSON map of config sections")
        return ack

    def ask(self, selector: str, tag_key, decode_reply, timeout_s: float, payload: bytes | None = None,
            per_try_s: float | None = None):
        """A get, retried until an ok reply decodes or the timeout passes; the decoded reply or None. A get already
        issued for ``tag_key`` (``prefetch``) is used first: its reply may be here already."""
        deadline = Deadline(timeout_s)
        prefetched = tag_key in self.replies

        def answer():
            for reply in self.replies.get(tag_key, []):
                if reply.ok is None:
                    continue
                try:
                    return decode_reply(reply.ok.payload.to_bytes())
                except ProtocolError as err:
                    self.rejects.add(err, selector)
            self.replies[tag_key] = []
            return "retry" if tag_key in self.gets_done else None

        try:
            while not deadline.expired():
                if not prefetched:
                    self._get(selector, tag_key, payload, max(min(deadline.left(), per_try_s or timeout_s), 0.01))
                prefetched = False
                got = self.wait_for(answer, deadline.left(), selector)
                if got is None:
                    return None
                if got != "retry":
                    return got
                time.sleep(RETRY_S)
            return None
        finally:
            self.replies.pop(tag_key, None)
            self.gets_done.discard(tag_key)

    def send_ready(self, episode: int, timeout_s: float) -> Ack:
        """Report ready for ``episode`` for every agent this process acts for (one get each)."""
        self.env_tokens_at_ready = self.env_tokens
        digest = self.digest()
        ack = None
        for j in self.acting_for:
            payload = encode(Ready(episode=episode, stats=self.last_stats, digest=digest), self.rid, j)
            ack = self.ask(keys.env_ready(self.rid, j), ("ready", episode, j),
                           lambda b: decode(b, Ack, self.rid, "env"), timeout_s, payload=payload, per_try_s=2.0)
            if ack is None:
                raise Stopped(f"env server did not acknowledge ready({episode}) within {timeout_s} s")
        return ack

    def digest(self) -> np.ndarray:
        """A fixed linear sketch of the consensus vectors (the same for every agent): the monitor's view."""
        if self.learner is None:
            return np.zeros(1, np.float32)
        flat = np.concatenate([v.astype(np.float64) for _, v in sorted(self.learner.consensus_vectors().items())])
        if self._sketch is None:
            self._sketch = Sketch(len(flat), self.cfg.digest_size)
        return self._sketch(flat)

    def model_counts(self) -> dict[str, int]:
        """What this process holds, in Table 1's terms (a double-Q reward critic counts as one critic)."""
        counts = getattr(self.learner, "model_counts", None)
        return counts() if counts else {"reward_critics": 1, "cost_critics": int(self.spec.safe), "actors": 1}

    # --- the parameter queryable ------------------------------------------------------------------------
    def _on_param_query(self, query: zenoh.Query) -> None:
        try:
            _, requester = keys.parse_pair_key(self.rid, str(query.key_expr), "params")
            round_k = int(keys.parse_selector_params(str(query.parameters))["round"])
            check_index(requester, self.run.n_agents, "requester")
        except (KeyError, ValueError, ProtocolError) as err:
            self.rejects.add(err if isinstance(err, ProtocolError) else ProtocolError(Reject.FIELD, str(err)),
                             str(query.selector))
            query.reply_err(b"bad parameter query")
            query.drop()
            return
        if self.serving_round < round_k < self.current_episode:
            self._not_in_round(round_k, requester, query)   # a round this agent skipped (it joined later)
            return
        if round_k > self.serving_round:
            if len(self.held_queries) >= MAX_HELD_QUERIES:
                self.rejects.add(ProtocolError(Reject.TOO_LARGE, "too many held queries"), str(query.selector))
                query.reply_err(b"too many queries held")
                query.drop()
                return
            self.held_queries.append((round_k, requester, query))
            return
        self._answer(round_k, requester, query)

    def _not_in_round(self, round_k: int, requester: int, query: zenoh.Query) -> None:
        """This agent takes no part in round k (it was restarted, or fell behind, and joined a later episode): say
        so at once, and send the asker the verdict "no link" so that it stops asking instead of waiting for the
        round timeout."""
        query.reply_err(f"not in round {round_k}".encode())
        query.drop()
        self._send_verdict(requester, round_k, False)
        self.counters["rounds_skipped_answers"] = self.counters.get("rounds_skipped_answers", 0) + 1

    def release_skipped_rounds(self, episode: int) -> None:
        """Answer the held queries of rounds before ``episode`` that this agent will never serve."""
        held, self.held_queries = self.held_queries, []
        for r, requester, query in held:
            if self.serving_round < r < episode:
                self._not_in_round(r, requester, query)
            else:
                self.held_queries.append((r, requester, query))

    def _answer(self, round_k: int, requester: int, query: zenoh.Query) -> None:
        if round_k < self.serving_round:
            self.rejects.add(ProtocolError(Reject.STALE, f"round {round_k} < {self.serving_round}"))
            query.reply_err(b"stale round")
        elif requester not in self.serving_to:
            self.rejects.add(ProtocolError(Reject.NOT_NEIGHBOUR, f"agent {requester} in round {round_k}"))
            query.reply_err(b"not a neighbour this round")
        else:
            query.reply(str(query.key_expr), self.serving_payload, congestion_control=BLOCK)
            self.counters["params_sent"] += 1
            self.sent_to.append(requester)
        query.drop()  # the query ends now, not when the object happens to be collected

    def serve_round(self, round_k: int, vectors: dict[str, np.ndarray], neighbours: list[int]) -> None:
        self.serving_round = round_k
        self.serving_payload = encode(Params(round=round_k, tensors=vectors), self.rid, self.agent)
        self.serving_to = set(neighbours)
        self.sent_to = []
        held, self.held_queries = self.held_queries, []
        for r, requester, query in held:
            if r > round_k:
                self.held_queries.append((r, requester, query))
            else:
                self._answer(r, requester, query)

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
        self._get(keys.topology_round(self.rid, round_k, self.agent), ("topology", round_k), None,
                  self.net.topology_timeout_s)

    # --- consensus ------------------------------------------------------------------------------------
    def _check_params(self, params: Params, round_k: int) -> dict[str, np.ndarray]:
        if params.round != round_k:
            raise ProtocolError(Reject.STALE if params.round < round_k else Reject.FIELD, f"round {params.round}")
        if set(params.tensors) != set(self.shapes["vectors"]):
            raise ProtocolError(Reject.FIELD, f"parameter groups {sorted(params.tensors)}")
        for name, arr in params.tensors.items():
            check_shape(arr, self.shapes["vectors"][name], name)
            norm = float(np.linalg.norm(arr))
            if norm > self.cfg.max_param_norm:
                raise ProtocolError(Reject.NORM, f"{name} has norm {norm:.3g} > {self.cfg.max_param_norm:g}")
        return params.tensors

    def _fetch(self, j: int, round_k: int, deadline: Deadline) -> None:
        self._get(keys.params_selector(self.rid, j, round_k, self.agent), ("params", j, round_k),
                  timeout_s=max(deadline.left(), 0.01))

    def _send_verdict(self, j: int, round_k: int, got: bool) -> None:
        self.session.put(keys.agent_verdict(self.rid, j, self.agent), encode(Verdict(round=round_k, got=got), self.rid, self.agent),
                         congestion_control=BLOCK)

    def _dropped_in_transport(self, j: int, round_k: int) -> bool:
        """Fault injection (``transport_loss``): discard j's parameters, as a lossy link would."""
        p = self.net.transport_loss
        return p > 0 and np.random.default_rng([self.run.seed, round_k, self.agent, j, 77]).random() < p

    def consensus_round(self, round_k: int) -> RoundReport:
        """Round k: fetch round-k neighbours' (ω^r, ω^c, θ, λ), mix with weights (52), a failed link's weight to
        self. With ``symmetric_links``, i tells each neighbour whether it got its parameters and uses a link only
        if both ends did, so both ends drop a failed link alike."""
        start = time.monotonic()
        report = RoundReport()
        topo = self.neighbours(round_k)
        if topo is None:
            self.rejects.add(ProtocolError(Reject.TIMEOUT, f"no topology for round {round_k}"))
            nbrs, weights, self_w = [], {}, 1.0
        else:
            nbrs = list(topo.neighbours)
            weights = {j: float(w) for j, w in zip(nbrs, topo.weights)}
            self_w = topo.self_weight
        own = self.learner.consensus_vectors()
        self.serve_round(round_k, own, nbrs)
        symmetric = self.net.symmetric_links
        received: dict[int, dict[str, np.ndarray]] = {}
        deadline = Deadline(self.net.round_timeout_s)
        # a neighbour known to be gone is a failed link at once (it mixes nothing this round either)
        pending = {j for j in nbrs if j in self.alive_agents}
        told: set[int] = set()
        for j in pending:
            self._fetch(j, round_k, deadline)

        def settled() -> bool:
            if pending:
                return False
            return not symmetric or all((round_k, j) in self.verdicts for j in received)

        while not settled() and not deadline.expired():
            self.pump(min(deadline.left(), 0.2))
            for j in list(pending):
                tag = ("params", j, round_k)
                for reply in self.replies.get(tag, []):
                    if reply.ok is None:
                        continue
                    try:
                        params = self._check_params(decode(reply.ok.payload.to_bytes(), Params, self.rid, j), round_k)
                    except ProtocolError as err:
                        self.rejects.add(err, keys.agent_params(self.rid, j, self.agent))
                        continue
                    pending.discard(j)
                    if self._dropped_in_transport(j, round_k):
                        self.counters["params_dropped"] += 1
                        break
                    received[j] = params
                    if symmetric:
                        self._send_verdict(j, round_k, True)
                        told.add(j)
                    break
                self.replies[tag] = []
                if j in pending and (j not in self.alive_agents or self.verdicts.get((round_k, j)) is False):
                    pending.discard(j)   # gone, or it already gave up on our link: stop asking
                elif j in pending and tag in self.gets_done and not deadline.expired():
                    self.gets_done.discard(tag)   # not reachable (yet) or no answer: ask again
                    time.sleep(RETRY_S)
                    self._fetch(j, round_k, deadline)
        for j in nbrs:
            self.replies.pop(("params", j, round_k), None)
            self.gets_done.discard(("params", j, round_k))
        failed = sorted(set(nbrs) - set(received))
        if symmetric:
            for j in failed:
                if j not in told:
                    self._send_verdict(j, round_k, False)
            grace = Deadline(self.net.verdict_grace_s)
            self.wait_for(lambda: True if all((round_k, j) in self.verdicts for j in received) else None,
                          grace.left(), f"verdicts of round {round_k}")
            for j in list(received):
                if self.verdicts.get((round_k, j)) is not True:   # it did not get ours, or never said: drop both ways
                    del received[j]
                    self.counters["links_dropped_by_peer"] += 1
        for key in [key for key in self.verdicts if key[0] <= round_k]:
            del self.verdicts[key]
        missing = sorted(set(nbrs) - set(received))
        if missing:
            self.rejects.add(ProtocolError(Reject.TIMEOUT, f"round {round_k}: no link with {missing}"))
        mixed, report.self_weight = mix(own, received, weights, self_w, clip=self.cfg.robust_clip)
        self.learner.load_consensus_vectors(mixed)
        self.counters["params_received"] += len(received)
        self.counters["params_failed"] += len(missing)
        self.counters["rounds"] += 1
        report.neighbours, report.received_from, report.missing = nbrs, sorted(received), missing
        report.seconds = time.monotonic() - start
        return report

    # --- one episode ----------------------------------------------------------------------------------
    def act(self, obs_ND: np.ndarray) -> dict[int, np.ndarray]:
        """The actions of every agent this process acts for, as float32 arrays (a discrete action as [index])."""
        if self.spec.decentralized:
            a = self.learner.act(obs_ND[self.agent])
            return {self.agent: np.atleast_1d(np.asarray(a, np.float32))}
        joint = self.learner.act_all(obs_ND)
        return {j: joint[j] for j in self.acting_for}

    def _step_outcome(self, episode: int, t: int):
        """The next step with this agent's reward and cost; ``OVERTAKEN`` once a later episode has begun (we fell
        behind, e.g. after a pause: waiting for the rest of this one would only delay joining the next)."""
        if (episode, t + 1) not in self.steps or any((episode, t, j) not in self.rewards for j in self.acting_for):
            return OVERTAKEN if any(e > episode for e, _ in self.steps) else None
        rewards = [self.rewards[(episode, t, j)] for j in self.acting_for]
        return (self.steps[(episode, t + 1)], float(np.mean([r.reward for r in rewards])),
                float(np.mean([r.cost for r in rewards])))

    def run_episode(self, episode: int, first_step: Step) -> tuple[dict[str, np.ndarray] | None, bool]:
        """Act through one episode. Returns its transitions (the complete prefix seen) and whether it was complete.
        The reward and cost are the agent's own, or the team mean for a central learner."""
        obs_list, act_list, rew_list, cost_list, term_list = [first_step.obs], [], [], [], []
        step = first_step
        complete = True
        while not step.done:
            t = step.t
            for j, action in self.act(step.obs).items():
                self.session.put(keys.agent_action(self.rid, j), encode(Action(episode=episode, t=t, action=action),
                                                                        self.rid, j), congestion_control=BLOCK)
            got = self.wait_for(lambda: self._step_outcome(episode, t),
                                self.net.step_timeout_s + self.net.action_timeout_s, f"step {episode}/{t + 1}")
            if got is None or got is OVERTAKEN:
                self.counters["steps_missed"] += 1
                complete = False
                break
            step, reward, cost = got
            if step.joint_action is None or step.joint_action.shape != (self.run.n_agents, self.shapes["act_dim"]):
                self.rejects.add(ProtocolError(Reject.SHAPE, "joint action missing or misshapen"))
                complete = False
                break
            obs_list.append(step.obs)
            act_list.append(step.joint_action)
            rew_list.append(reward)
            cost_list.append(cost)
            term_list.append(step.done and step.terminated)
        for key in [k for k in self.steps if k[0] <= episode]:
            del self.steps[key]
        for key in [k for k in self.rewards if k[0] <= episode]:
            del self.rewards[key]
        if not act_list:
            return None, complete
        return {"obs": np.stack(obs_list), "act": np.stack(act_list), "reward": np.array(rew_list, np.float32),
                "cost": np.array(cost_list, np.float32), "terminated": np.array(term_list, bool)}, complete

    def train(self, episode: dict[str, np.ndarray] | None) -> dict[str, float]:
        """The linear algorithm learns on-policy from the episode just played, one update per step; the others
        store it and take ``gradient_steps`` steps on batches from the buffer once it holds a batch."""
        stats: dict[str, float] = {}
        if self.spec.linear:
            if episode is None:
                return stats
            for t in range(len(episode["act"])):
                stats = self.learner.update(episode["obs"][t], episode["act"][t, :, 0].astype(np.int64),
                                            float(episode["reward"][t]), float(episode["cost"][t]),
                                            episode["obs"][t + 1], bool(episode["terminated"][t]))
                self.counters["gradient_steps"] += 1
            return stats
        if episode is not None:
            self.replay.add_episode(episode["obs"], episode["act"], episode["reward"], episode["cost"],
                                    episode["terminated"])
        if len(self.replay) < self.cfg.batch_size:
            return stats
        for _ in range(self.cfg.gradient_steps):
            stats = self.learner.update(self.replay.sample(self.cfg.batch_size, self.rng))
            self.counters["gradient_steps"] += 1
        return stats

    # --- checkpoints ----------------------------------------------------------------------------------
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoints" / f"{self.name}.pt"

    def save_checkpoint(self, next_episode: int) -> None:
        path = self.checkpoint_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".pt.tmp")
        state = {"learner": _tensors(self.learner.state_dict()), "next_episode": next_episode, "name": self.name,
                 "algo": self.spec.name, "counters": dict(self.counters),
                 "replay": (_tensors(self.replay.recent(self.cfg.checkpoint_buffer_episodes))
                            if self.replay is not None else None),
                 "rng": self.rng.bit_generator.state}
        with open(tmp, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    def load_checkpoint(self) -> None:
        """A restarted agent (same id, same run folder) continues from its last checkpoint."""
        path = self.checkpoint_path()
        if not path.exists():
            return
        try:
            state = torch.load(path, weights_only=True)
            if state["algo"] != self.spec.name or state["name"] != self.name:
                raise ValueError(f"checkpoint of {state['name']} ({state['algo']})")
            self.learner.load_state_dict(_arrays(state["learner"]) if self.spec.linear else state["learner"])
        except Exception as exc:  # noqa: BLE001 - a bad checkpoint must not be half-loaded silently
            raise Stopped(f"cannot resume from {path}: {exc}") from None
        self.counters.update(state["counters"])
        if self.replay is not None and state.get("replay") is not None:
            self.replay.add_recent({k: v.numpy() for k, v in state["replay"].items()})
        self.rng.bit_generator.state = state["rng"]
        self.resumed_from = int(state["next_episode"])
        log.info("%s resumed from %s (episode %d, λ %.4f, α %.4f)", self.name, path, self.resumed_from,
                 self.learner.lam, self.learner.alpha)

    # --- start-up -------------------------------------------------------------------------------------
    def declare(self) -> list:
        rid = self.rid
        decls = [self.session.declare_subscriber(keys.env_step(rid), self.inbox.callback("step")),
                 self.session.declare_subscriber(keys.env_control(rid), self.inbox.callback("control")),
                 self.session.liveliness().declare_subscriber(keys.alive(rid, "env"), self.inbox.callback("env_alive"),
                                                              history=True)]
        for j in self.acting_for:
            decls.append(self.session.declare_subscriber(keys.agent_reward(rid, j), self.inbox.callback("reward")))
        if self.spec.decentralized:
            decls.append(self.session.declare_queryable(keys.agent_params(rid, self.agent, "*"),
                                                        self.inbox.callback("pquery")))
            decls.append(self.session.declare_subscriber(keys.agent_verdict(rid, self.agent, "*"),
                                                         self.inbox.callback("verdict")))
            decls.append(self.session.liveliness().declare_subscriber(keys.alive_agents(rid),
                                                                       self.inbox.callback("alive"), history=True))
        return decls

    def announce(self) -> list:
        """Liveliness tokens, declared once the learner is built: from now on the env server waits for us."""
        return [self.session.liveliness().declare_token(keys.alive(self.rid, "agent", j)) for j in self.acting_for]

    def build(self, ack: Ack) -> None:
        """Size the learner from the served task's spec; a restarted process would load its checkpoint here."""
        if ack.n_agents != self.run.n_agents:
            raise Stopped(f"env serves {ack.n_agents} agents, this run has {self.run.n_agents}")
        n, seed = self.run.n_agents, self.run.seed * 7919 + max(self.agent, 0)
        self.shapes = {"obs_dim": ack.obs_dim, "act_dim": ack.act_dim}
        if self.spec.linear:
            if ack.n_actions < 1:
                raise Stopped(f"{self.spec.name} needs discrete actions; the task's are continuous")
            from agent_node.linear import LinearDPDAC
            self.learner = LinearDPDAC(agent=self.agent, n_agents=n, obs_dim=ack.obs_dim, n_actions=ack.n_actions,
                                       cfg=self.linear_cfg, seed=seed)
        elif ack.n_actions:
            raise Stopped(f"{self.spec.name} needs continuous actions; the task's are discrete")
        elif self.spec.decentralized:
            self.learner = Learner(agent=self.agent, n_agents=n, obs_dim=ack.obs_dim, act_dim=ack.act_dim,
                                   cfg=self.cfg, episode_length=self.run.episode_length, seed=seed)
        else:
            from agent_node.central import CentralLearner
            self.learner = CentralLearner(n_agents=n, obs_dim=ack.obs_dim, act_dim=ack.act_dim, cfg=self.cfg,
                                          episode_length=self.run.episode_length, seed=seed,
                                          shared_actor=self.spec.shared_actor)
        if not self.spec.linear:
            self.replay = EpisodeReplay(self.cfg.buffer_size, self.run.episode_length, n, ack.obs_dim, ack.act_dim)
        self.shapes["vectors"] = {k: v.shape for k, v in self.learner.consensus_vectors().items()}
        self.load_checkpoint()
        models = self.out / "models"
        models.mkdir(exist_ok=True)
        (models / f"{self.name}.json").write_text(json.dumps({
            "algo": self.spec.name, "acting_for": self.acting_for, **self.model_counts(),
            "consensus_parameters": {k: int(np.prod(v)) for k, v in self.shapes["vectors"].items()}}, indent=2))
        self.act(np.zeros((n, ack.obs_dim), np.float32))  # warm up before the clock starts
        log.info("%s up (pid %d): %s, obs %d, act %d, %d consensus parameters", self.name, os.getpid(), self.spec.name,
                 ack.obs_dim, ack.act_dim, sum(int(np.prod(s)) for s in self.shapes["vectors"].values()))

    # --- main -----------------------------------------------------------------------------------------
    def iterate(self, episode: int, first: Step) -> dict:
        """One training iteration: play the episode, learn, one consensus round. Returns the CSV row."""
        t0 = time.monotonic()
        if self.spec.decentralized:
            self.prefetch_neighbours(episode)
        transitions, complete = self.run_episode(episode, first)
        t1 = time.monotonic()
        stats = self.train(transitions)
        t2 = time.monotonic()
        report = self.consensus_round(episode) if self.spec.decentralized else RoundReport(seconds=0.0)
        self.counters["episodes"] += 1
        ret = float(transitions["reward"].sum()) if transitions is not None else 0.0
        self.last_stats = {"lambda": self.learner.lam, "alpha": self.learner.alpha, "round_s": report.seconds,
                           "train_s": t2 - t1, "neighbours_missing": float(len(report.missing)),
                           "rejected": float(self.rejects.total()), **stats}
        return {"episode": episode, "return": ret, "complete": int(complete), "lambda": self.learner.lam,
                "alpha": self.learner.alpha, **stats, "act_s": t1 - t0, "train_s": t2 - t1,
                "round_s": report.seconds, "neighbours": ";".join(map(str, report.neighbours)),
                "received_from": ";".join(map(str, report.received_from)),
                "sent_to": ";".join(map(str, sorted(self.sent_to))), "missing": ";".join(map(str, report.missing)),
                "self_weight": report.self_weight, **self.counters, **self.rejects.as_dict(),
                "buffer": len(self.replay) if self.replay is not None else 0}

    def run_forever(self) -> int:
        torch.set_num_threads(1)
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "stopping", True))
        self.session = open_session(self.net, name=self.name, agent=self.agent if self.agent >= 0 else None)
        decls = []
        csv_file = None
        try:
            decls = self.declare()
            ack = self.ask(keys.env_spec(self.rid), ("spec",),
                           lambda b: self.read_spec(decode(b, Ack, self.rid, "env")),
                           self.net.start_timeout_s, per_try_s=2.0)
            if ack is None:
                raise Stopped(f"no env server answered within {self.net.start_timeout_s} s")
            if self.settings and ack.settings:
                differ = settings_differences(self.settings, json.loads(ack.settings))
                if differ:
                    raise Stopped("this host's run settings differ from the env server's (launch every host with "
                                  "the same run flags, docs/multi-host.md): " + "; ".join(differ))
            self.build(ack)
            decls += self.announce()
            csv_path = self.out / f"{self.name}.csv"
            header = _csv_header(csv_path)   # a restarted or resumed agent appends to its own history
            csv_file = open(csv_path, "a", newline="")
            writer = csv.DictWriter(csv_file, fieldnames=header, extrasaction="ignore") if header else None
            episode = self.current_episode = self.send_ready(ack.episode, self.net.start_timeout_s).episode
            self.release_skipped_rounds(episode)   # joining later (restarted): rounds before this one are not ours
            while episode < self.run.episodes:
                # the newest episode start: after a pause, episodes that went by meanwhile are not replayed; or an
                # env server that came up after ours acknowledged our ready (it was killed and restarted while
                # waiting for the others): it never got that ready and waits for it
                first = self.wait_for(lambda: next((s for (e, t), s in sorted(self.steps.items(), reverse=True)
                                                    if t == 0 and e >= episode), None)
                                      or (ENV_RESTARTED if self.env_tokens > self.env_tokens_at_ready else None),
                                      self.net.start_timeout_s, f"start of episode {episode}")
                if first is None:
                    raise Stopped(f"no episode started within {self.net.start_timeout_s} s")
                if first is ENV_RESTARTED:
                    log.info("%s: a new env server is up; ready for episode %d again", self.name, episode)
                    self.send_ready(episode, self.net.start_timeout_s)
                    continue
                episode = self.current_episode = first.episode
                for key in [k for k in self.steps if k[0] < episode]:
                    del self.steps[key]
                self.release_skipped_rounds(episode)
                row = self.iterate(episode, first)
                if writer is None:
                    writer = csv.DictWriter(csv_file, fieldnames=list(row) + [k for k in CSV_LOSSES if k not in row],
                                            extrasaction="ignore")
                    writer.writeheader()
                writer.writerow(row)
                csv_file.flush()
                episode += 1
                if self.cfg.checkpoint_every and episode % self.cfg.checkpoint_every == 0:
                    self.save_checkpoint(episode)
                self.send_ready(episode, self.net.barrier_timeout_s + self.net.start_timeout_s)
            self.save_checkpoint(episode)
            log.info("%s done: %d episodes, %d gradient steps, %d rounds, rejects %s", self.name,
                     self.counters["episodes"], self.counters["gradient_steps"], self.counters["rounds"],
                     dict(self.rejects.counts))
            return 0
        except Stopped as why:
            if self.stopping:
                log.info("%s stopping: %s", self.name, why)
                if self.learner is not None:
                    self.save_checkpoint(self.counters["episodes"])
                return 0
            log.error("%s giving up: %s", self.name, why)
            return 2
        finally:
            for _, _, q in self.held_queries:
                q.reply_err(b"agent stopping")
                q.drop()
            self.held_queries = []
            for d in decls:
                d.undeclare()
            self.session.close()
            if csv_file:
                csv_file.close()


def _csv_header(path: Path) -> list[str] | None:
    if not path.exists() or path.stat().st_size == 0:
        return None
    with open(path, newline="") as fh:
        return next(csv.reader(fh), None)


def _tensors(obj):
    """numpy arrays -> tensors, recursively, so ``torch.load(weights_only=True)`` can read the checkpoint."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: _tensors(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tensors(v) for v in obj)
    return obj


def _arrays(obj):
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: _arrays(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_arrays(v) for v in obj)
    return obj


CSV_LOSSES = ("loss_critic_r", "loss_critic_c", "loss_actor", "loss_dual", "qc_mean", "loss_alpha", "entropy")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agent_node", description=__doc__)
    parser.add_argument("--config", required=True, type=Path, help="the run's config.json")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--agent-id", type=int, help="this agent's index i in [0, N)")
    who.add_argument("--central", action="store_true", help="be the central learner of masac / masac-lag")
    args = parser.parse_args(argv)
    name = "central" if args.central else f"agent{args.agent_id}"
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {name} %(levelname)s %(message)s")
    run = read_section(args.config, "run", RunConfig)
    net = read_section(args.config, "net", NetConfig)
    cfg = read_section(args.config, "learner", LearnerConfig)
    spec = algo(cfg.algo)
    if args.central != (not spec.decentralized):
        parser.error(f"{spec.name} runs {'one --central learner' if not spec.decentralized else 'N --agent-id nodes'}")
    if not args.central and not 0 <= args.agent_id < run.n_agents:
        parser.error(f"--agent-id {args.agent_id} outside [0, {run.n_agents})")
    linear_cfg = None
    if spec.linear:
        from agent_node.linear import LinearConfig
        linear_cfg = read_section(args.config, "linear", LinearConfig)
    return AgentNode(run, net, cfg, None if args.central else args.agent_id, linear_cfg=linear_cfg,
                     settings=shared_settings(args.config)).run_forever()


if __name__ == "__main__":
    exit_process(main())
