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
import logging
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import zenoh

from agent_node.config import LearnerConfig
from agent_node.consensus import mix
from agent_node.learner import Learner
from agent_node.replay import EpisodeReplay
from swarm_proto import keys
from swarm_proto.config import RunConfig, read_section
from swarm_proto.messages import (Ack, Action, Control, Neighbours, Params, ProtocolError, Ready, Reject,
                                  RejectCounter, Reward, Step, check_index, check_shape, decode, encode)
from swarm_proto.session import BLOCK, Deadline, Inbox, NetConfig, open_session

log = logging.getLogger("agent")
RETRY_S = 0.02          # pause before re-asking a queryable that was not (yet) reachable
MAX_HELD_QUERIES = 64   # parameter queries held for a future round, at most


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
    def __init__(self, run: RunConfig, net: NetConfig, cfg: LearnerConfig, agent: int):
        self.run, self.net, self.cfg, self.agent = run, net, cfg, agent
        self.rid = run.run_id
        self.out = Path(run.out_dir)
        self.inbox = Inbox()
        self.rejects = RejectCounter(f"agent {agent}")
        self.stopping = False
        self.rng = np.random.default_rng([run.seed, 1000 + agent])
        self.steps: dict[tuple[int, int], Step] = {}
        self.rewards: dict[tuple[int, int], Reward] = {}
        # Parameter serving: the round we answer for, its payload, who may have it, queries held for later.
        self.serving_round = -1
        self.serving_payload = b""
        self.serving_to: set[int] = set()
        self.held_queries: list[tuple[int, int, zenoh.Query]] = []
        self.sent_to: list[int] = []
        self.replies: dict[tuple[int, int], list] = {}   # (round, owner) -> [replies]; key present: get running
        self.gets_done: set[tuple[int, int]] = set()
        self.counters = {"params_sent": 0, "params_received": 0, "params_failed": 0, "steps_missed": 0,
                         "episodes": 0, "gradient_steps": 0, "rounds": 0}
        self.current_episode = 0
        self.learner: Learner | None = None
        self.replay: EpisodeReplay | None = None
        self.shapes: dict[str, tuple] = {}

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
                msg = decode(payload, Reward, self.rid, "env")
                if msg.episode < self.current_episode:
                    raise ProtocolError(Reject.STALE, f"reward of episode {msg.episode} < {self.current_episode}")
                if (msg.episode, msg.t) in self.rewards:
                    raise ProtocolError(Reject.DUPLICATE, f"reward {msg.episode}/{msg.t}")
                self.rewards[(msg.episode, msg.t)] = msg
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
        put_reply = self.inbox.callback("reply")
        put_done = self.inbox.callback("get_done")
        handler = zenoh.handlers.Callback(lambda r: put_reply((tag_key, r)), lambda: put_done(tag_key))
        self.session.get(selector, handler, payload=payload, timeout=timeout_s, congestion_control=BLOCK)

    def ask(self, selector: str, tag_key, decode_reply, timeout_s: float, payload: bytes | None = None,
            per_try_s: float | None = None):
        """A get, retried until an ok reply decodes or the timeout passes; the decoded reply or None."""
        deadline = Deadline(timeout_s)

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
                self._get(selector, tag_key, payload, max(min(deadline.left(), per_try_s or timeout_s), 0.01))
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

    def send_ready(self, episode: int, stats: dict[str, float], timeout_s: float) -> Ack:
        digest = self.learner.digest() if self.learner else np.zeros(1, np.float32)
        payload = encode(Ready(episode=episode, stats=stats, digest=digest), self.rid, self.agent)
        ack = self.ask(keys.env_ready(self.rid), ("ready", episode),
                       lambda b: decode(b, Ack, self.rid, "env"), timeout_s, payload=payload, per_try_s=2.0)
        if ack is None:
            raise Stopped(f"env server did not acknowledge ready({episode}) within {timeout_s} s")
        return ack

    # --- the parameter queryable ------------------------------------------------------------------------
    def _on_param_query(self, query: zenoh.Query) -> None:
        try:
            params = keys.parse_selector_params(str(query.parameters))
            round_k, requester = int(params["round"]), int(params["from"])
            check_index(requester, self.run.n_agents, "requester")
        except (KeyError, ValueError, ProtocolError) as err:
            self.rejects.add(err if isinstance(err, ProtocolError) else ProtocolError(Reject.FIELD, str(err)),
                             str(query.selector))
            query.reply_err(b"bad parameter query")
            query.drop()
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

    def _answer(self, round_k: int, requester: int, query: zenoh.Query) -> None:
        if round_k < self.serving_round:
            self.rejects.add(ProtocolError(Reject.STALE, f"round {round_k} < {self.serving_round}"))
            query.reply_err(b"stale round")
        elif requester not in self.serving_to:
            self.rejects.add(ProtocolError(Reject.NOT_NEIGHBOUR, f"agent {requester} in round {round_k}"))
            query.reply_err(b"not a neighbour this round")
        else:
            query.reply(keys.agent_params(self.rid, self.agent), self.serving_payload, congestion_control=BLOCK)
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

    # --- consensus ------------------------------------------------------------------------------------
    def _check_params(self, params: Params, round_k: int) -> dict[str, np.ndarray]:
        if params.round != round_k:
            raise ProtocolError(Reject.STALE if params.round < round_k else Reject.FIELD, f"round {params.round}")
        if set(params.tensors) != set(self.shapes["vectors"]):
            raise ProtocolError(Reject.FIELD, f"parameter groups {sorted(params.tensors)}")
        for name, arr in params.tensors.items():
            check_shape(arr, self.shapes["vectors"][name], name)
        return params.tensors

    def consensus_round(self, round_k: int) -> RoundReport:
        """Round k: fetch round-k neighbours' (ω^r, ω^c, θ, λ), mix with weights (52), missing -> self."""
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
        received: dict[int, dict[str, np.ndarray]] = {}
        deadline = Deadline(self.net.round_timeout_s)
        pending = set(nbrs)
        for j in pending:
            self._get(keys.params_selector(self.rid, j, round_k, self.agent), ("params", j, round_k),
                      timeout_s=deadline.left())
        while pending and not deadline.expired():
            self.pump(min(deadline.left(), 0.2))
            for j in list(pending):
                tag = ("params", j, round_k)
                for reply in self.replies.get(tag, []):
                    if reply.ok is None:
                        continue
                    try:
                        received[j] = self._check_params(
                            decode(reply.ok.payload.to_bytes(), Params, self.rid, j), round_k)
                        pending.discard(j)
                    except ProtocolError as err:
                        self.rejects.add(err, keys.agent_params(self.rid, j))
                self.replies[tag] = []
                if j in pending and tag in self.gets_done and not deadline.expired():
                    self.gets_done.discard(tag)   # not reachable (yet) or no answer: ask again
                    time.sleep(RETRY_S)
                    self._get(keys.params_selector(self.rid, j, round_k, self.agent), tag,
                              timeout_s=max(deadline.left(), 0.01))
        for j in nbrs:
            self.replies.pop(("params", j, round_k), None)
            self.gets_done.discard(("params", j, round_k))
        if pending:
            self.rejects.add(ProtocolError(Reject.TIMEOUT, f"round {round_k}: no parameters from {sorted(pending)}"))
        mixed, report.self_weight = mix(own, received, weights, self_w)
        self.learner.load_consensus_vectors(mixed)
        self.counters["params_received"] += len(received)
        self.counters["params_failed"] += len(pending)
        self.counters["rounds"] += 1
        report.neighbours, report.received_from, report.missing = nbrs, sorted(received), sorted(pending)
        report.seconds = time.monotonic() - start
        return report

    # --- one episode ----------------------------------------------------------------------------------
    def run_episode(self, episode: int, first_step: Step) -> tuple[list, bool]:
        """Act through one episode; returns the complete prefix of transitions seen."""
        obs_list, act_list, rew_list, cost_list, term_list = [first_step.obs], [], [], [], []
        step = first_step
        complete = True
        while not step.done:
            t = step.t
            action = self.learner.act(step.obs[self.agent])
            self.session.put(keys.agent_action(self.rid, self.agent),
                             encode(Action(episode=episode, t=t, action=action), self.rid, self.agent),
                             congestion_control=BLOCK)
            got = self.wait_for(lambda: (self.steps.get((episode, t + 1)), self.rewards.get((episode, t)))
                                if (episode, t + 1) in self.steps and (episode, t) in self.rewards else None,
                                self.net.step_timeout_s + self.net.action_timeout_s, f"step {episode}/{t + 1}")
            if got is None:
                self.counters["steps_missed"] += 1
                complete = False
                break
            step, reward = got
            if step.joint_action is None or step.joint_action.shape != (self.run.n_agents, self.shapes["act_dim"]):
                self.rejects.add(ProtocolError(Reject.SHAPE, "joint action missing or misshapen"))
                complete = False
                break
            obs_list.append(step.obs)
            act_list.append(step.joint_action)
            rew_list.append(reward.reward)
            cost_list.append(reward.cost)
            term_list.append(step.done and step.terminated)
        for key in [k for k in self.steps if k[0] <= episode]:
            del self.steps[key]
        for key in [k for k in self.rewards if k[0] <= episode]:
            del self.rewards[key]
        if act_list:
            self.replay.add_episode(np.stack(obs_list), np.stack(act_list), np.array(rew_list, np.float32),
                                    np.array(cost_list, np.float32), np.array(term_list, bool))
        return rew_list, complete

    def train(self) -> dict[str, float]:
        stats: dict[str, float] = {}
        if len(self.replay) < self.cfg.batch_size:
            return stats
        for _ in range(self.cfg.gradient_steps):
            stats = self.learner.update(self.replay.sample(self.cfg.batch_size, self.rng))
            self.counters["gradient_steps"] += 1
        return stats

    # --- checkpoints ----------------------------------------------------------------------------------
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoints" / f"agent_{self.agent}.pt"

    def save_checkpoint(self, next_episode: int) -> None:
        path = self.checkpoint_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".pt.tmp")
        state = {"learner": self.learner.state_dict(), "next_episode": next_episode, "agent": self.agent,
                 "counters": dict(self.counters)}
        with open(tmp, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    # --- main -----------------------------------------------------------------------------------------
    def run_forever(self) -> int:
        torch.set_num_threads(1)
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "stopping", True))
        self.session = open_session(self.net)
        decls = []
        csv_file = None
        try:
            rid, i = self.rid, self.agent
            decls.append(self.session.declare_subscriber(keys.env_step(rid), self.inbox.callback("step")))
            decls.append(self.session.declare_subscriber(keys.agent_reward(rid, i), self.inbox.callback("reward")))
            decls.append(self.session.declare_subscriber(keys.env_control(rid), self.inbox.callback("control")))
            decls.append(self.session.declare_queryable(keys.agent_params(rid, i), self.inbox.callback("pquery")))
            decls.append(self.session.liveliness().declare_token(keys.alive(rid, "agent", i)))
            ack = self.ask(keys.env_spec(rid), ("spec",), lambda b: decode(b, Ack, self.rid, "env"),
                           self.net.start_timeout_s, per_try_s=2.0)
            if ack is None:
                raise Stopped(f"no env server answered within {self.net.start_timeout_s} s")
            if ack.n_agents != self.run.n_agents:
                raise Stopped(f"env serves {ack.n_agents} agents, this run has {self.run.n_agents}")
            self.shapes = {"obs_dim": ack.obs_dim, "act_dim": ack.act_dim}
            self.learner = Learner(agent=i, n_agents=self.run.n_agents, obs_dim=ack.obs_dim, act_dim=ack.act_dim,
                                   cfg=self.cfg, episode_length=self.run.episode_length,
                                   seed=self.run.seed * 7919 + i)
            self.shapes["vectors"] = self.learner.consensus_shapes()
            self.replay = EpisodeReplay(self.cfg.buffer_size, self.run.episode_length, self.run.n_agents,
                                        ack.obs_dim, ack.act_dim)
            log.info("agent %d up (pid %d): obs %d, act %d, %d consensus parameters", i, os.getpid(), ack.obs_dim,
                     ack.act_dim,
                     sum(int(np.prod(s)) for s in self.shapes["vectors"].values()))
            self.learner.act(np.zeros(ack.obs_dim, np.float32))  # warm up before the clock starts
            csv_file = open(self.out / f"agent_{i}.csv", "w", newline="")
            writer = None
            episode = self.send_ready(ack.episode, {}, self.net.start_timeout_s).episode
            while episode < self.run.episodes:
                first = self.wait_for(lambda: next((s for (e, t), s in sorted(self.steps.items())
                                                    if t == 0 and e >= episode), None),
                                      self.net.start_timeout_s, f"start of episode {episode}")
                if first is None:
                    raise Stopped(f"no episode started within {self.net.start_timeout_s} s")
                episode = self.current_episode = first.episode
                t0 = time.monotonic()
                rewards, complete = self.run_episode(episode, first)
                t1 = time.monotonic()
                stats = self.train()
                t2 = time.monotonic()
                report = self.consensus_round(episode)
                self.counters["episodes"] += 1
                row = {"episode": episode, "return": float(np.sum(rewards)), "complete": int(complete),
                       "lambda": self.learner.lam, "alpha": self.learner.alpha, **stats,
                       "act_s": t1 - t0, "train_s": t2 - t1, "round_s": report.seconds,
                       "neighbours": ";".join(map(str, report.neighbours)),
                       "received_from": ";".join(map(str, report.received_from)),
                       "sent_to": ";".join(map(str, sorted(self.sent_to))),
                       "missing": ";".join(map(str, report.missing)), "self_weight": report.self_weight,
                       **self.counters, **self.rejects.as_dict(), "buffer": len(self.replay)}
                if writer is None:
                    fields = list(row) + [k for k in ("loss_critic_r", "loss_critic_c", "loss_actor", "loss_dual",
                                                      "qc_mean", "loss_alpha", "entropy") if k not in row]
                    writer = csv.DictWriter(csv_file, fieldnames=fields, extrasaction="ignore")
                    writer.writeheader()
                writer.writerow(row)
                csv_file.flush()
                episode += 1
                if self.cfg.checkpoint_every and episode % self.cfg.checkpoint_every == 0:
                    self.save_checkpoint(episode)
                ready_stats = {"lambda": self.learner.lam, "alpha": self.learner.alpha,
                               "round_s": report.seconds, "train_s": t2 - t1,
                               "neighbours_missing": float(len(report.missing)),
                               "rejected": float(self.rejects.total()), **stats}
                self.send_ready(episode, ready_stats, self.net.barrier_timeout_s + self.net.start_timeout_s)
            self.save_checkpoint(episode)
            log.info("agent %d done: %d episodes, %d gradient steps, %d rounds, rejects %s", i,
                     self.counters["episodes"], self.counters["gradient_steps"], self.counters["rounds"],
                     dict(self.rejects.counts))
            return 0
        except Stopped as why:
            if self.stopping:
                log.info("agent %d stopping: %s", self.agent, why)
                if self.learner is not None:
                    self.save_checkpoint(self.counters["episodes"])
                return 0
            log.error("agent %d giving up: %s", self.agent, why)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agent_node", description=__doc__)
    parser.add_argument("--config", required=True, type=Path, help="the run's config.json")
    parser.add_argument("--agent-id", required=True, type=int, help="this agent's index i in [0, N)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s agent{args.agent_id} %(levelname)s %(message)s")
    run = read_section(args.config, "run", RunConfig)
    if not 0 <= args.agent_id < run.n_agents:
        parser.error(f"--agent-id {args.agent_id} outside [0, {run.n_agents})")
    net = read_section(args.config, "net", NetConfig)
    cfg = read_section(args.config, "learner", LearnerConfig)
    return AgentNode(run, net, cfg, args.agent_id).run_forever()


if __name__ == "__main__":
    raise SystemExit(main())
