"""Agent node: one OS process per agent, with its own replay buffer, networks, λ_i and α_i.

Each iteration (DESIGN section 2): act every step of an episode on the one Step message the env server sends this
agent per step, store the transitions, do the gradient step(s) of (13)-(16), then consensus round k = episode:
push the parameters to the round-k neighbours (known since the start of the episode, from the topology service),
collect theirs and mix (``exchange.ParameterExchange``), and report ready for the next episode.

The parts: ``link`` (the wire: mailbox, validation, publishers), ``exchange`` (one round), ``checkpoint``,
``factory`` (the learner of an algorithm), ``csvlog``; this file keeps the loop.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import time
from pathlib import Path

import numpy as np
import torch

from agent_node import checkpoint
from agent_node.algorithms import algo
from agent_node.config import LearnerConfig
from agent_node.consensus import Sketch
from agent_node.csvlog import CsvLog
from agent_node.exchange import ParameterExchange, RoundReport, poisoned
from agent_node.factory import TaskMismatch, make_learner
from agent_node.link import EXIT_UNRECOVERABLE, AgentLink, Stopped, Unrecoverable
from agent_node.replay import EpisodeReplay
from swarm_proto import keys
from swarm_proto.config import RunConfig, read_section, settings_differences, shared_settings
from swarm_proto.messages import Ack, Neighbours, ProtocolError, Reject, RejectCounter, check_index, decode
from swarm_proto.net import Deadline, NetConfig
from swarm_transport import exit_process, open_session, trace
from swarm_transport.stats import StatsPublisher

log = logging.getLogger("agent")
OVERTAKEN = object()    # a later episode started while we waited for a step of this one
OVERTAKEN_GRACE_S = 0.5   # how long the next step may be late before a later episode's start counts as overtaking
RETRY_S = 0.02          # pause before re-asking a queryable that was not (yet) reachable
READY_RESEND_S = 1.0    # a ready report is put again this often until its episode starts (a lost put costs 1 s)

__all__ = ["AgentNode", "Stopped", "main"]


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
        self.rejects = RejectCounter(self.name)
        self.rng = np.random.default_rng([run.seed, 1000 + self.agent + 1])
        self.counters = {"params_sent": 0, "params_received": 0, "params_failed": 0, "params_dropped": 0,
                         "links_dropped_by_peer": 0, "steps_missed": 0, "episodes": 0, "gradient_steps": 0,
                         "rounds": 0, "rounds_skipped_answers": 0}
        self.link: AgentLink | None = None
        self.learner = None
        self.replay: EpisodeReplay | None = None
        self.shapes: dict[str, tuple] = {}
        self.last_stats: dict[str, float] = {}
        self.resumed_from = -1
        self._sketch: Sketch | None = None
        self._vectors_now: dict[str, np.ndarray] | None = None   # the consensus vectors as the last round left them
        self._cpu_end = 0.0
        self.last_report = RoundReport()   # the last round's links, for the monitor

    # --- queries we make ---------------------------------------------------------------------------------
    def ask(self, selector: str, tag_key, decode_reply, timeout_s: float, per_try_s: float | None = None):
        """A get, retried until an ok reply decodes or the timeout passes; the decoded reply or None. A get already
        issued for ``tag_key`` (``prefetch_neighbours``) is used first: its reply may be here already."""
        link = self.link
        deadline = Deadline(timeout_s)
        prefetched = tag_key in link.replies

        def answer():
            for reply in link.replies.get(tag_key, []):
                if reply.ok is None:
                    continue
                try:
                    return decode_reply(reply.ok.payload.to_bytes())
                except ProtocolError as err:
                    self.rejects.add(err, selector)
            link.replies[tag_key] = []
            return "retry" if tag_key in link.gets_done else None

        try:
            while not deadline.expired():
                if not prefetched:
                    link.get(selector, tag_key, max(min(deadline.left(), per_try_s or timeout_s), 0.01))
                prefetched = False
                got = link.wait_for(answer, deadline.left(), selector)
                if got is None:
                    return None
                if got != "retry":
                    return got
                time.sleep(RETRY_S)
            return None
        finally:
            link.replies.pop(tag_key, None)
            link.gets_done.discard(tag_key)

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

    def wait_for_episode(self, episode: int, timeout_s: float):
        """Report ready for ``episode`` and wait for it, or the newest of a chain of later starts, to begin; its first
        Step, or None.

        The report is a put: it is put again every READY_RESEND_S, and at once when a (re)started env server appears,
        until an episode starts. After a pause, episodes that went by meanwhile are not replayed."""
        link = self.link
        digest = self.digest()
        sent_at, tokens = -1e9, -1
        begun = time.monotonic()

        def started():
            nonlocal sent_at, tokens
            # The env server starts every episode in turn, so the starts an agent that was paused finds waiting
            # are consecutive from its own: it joins the newest of that chain (the episodes in between are not
            # replayed). A start that is not part of the chain (one forged Step) counts only once ours is a
            # step_timeout_s late.
            starts = {e: slot for (e, t), slot in link.steps.items()
                      if t == 0 and e >= episode and (len(slot) == len(self.acting_for) or not self.spec.decentralized)}
            top = episode - 1
            while top + 1 in starts:
                top += 1
            if top < episode and starts and time.monotonic() - begun >= self.net.step_timeout_s:
                top = max(starts)
            if top >= episode:
                return next(iter(starts[top].values()))
            if time.monotonic() - sent_at >= READY_RESEND_S or link.env_tokens != tokens:
                link.put_ready(episode, self.last_stats, digest)
                sent_at, tokens = time.monotonic(), link.env_tokens
            return None
        return link.wait_for(started, timeout_s, f"start of episode {episode}")

    def wait_for_stop(self, episode: int) -> None:
        """After the last episode: report ready once more (its stats end the env server's metrics) and wait for the
        stop it sends once every agent did, or for the env server to go."""
        link = self.link
        digest = self.digest()
        sent_at = -1e9

        def over():
            nonlocal sent_at
            if not link.env_alive:
                return True
            if time.monotonic() - sent_at >= READY_RESEND_S:
                link.put_ready(episode, self.last_stats, digest)
                sent_at = time.monotonic()
            return None
        try:
            link.wait_for(over, self.net.barrier_timeout_s, "the stop command")
        except Stopped:
            pass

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

    @property
    def lambda_max(self) -> float:
        """The upper end of Γ_λ: the linear algorithm's own, else the learner's."""
        return self.linear_cfg.lambda_max if self.spec.linear and self.linear_cfg else self.cfg.lambda_max

    def model_counts(self) -> dict[str, int]:
        """What this process holds, in Table 1's terms (a double-Q reward critic counts as one critic)."""
        counts = getattr(self.learner, "model_counts", None)
        return counts() if counts else {"reward_critics": 1, "cost_critics": int(self.spec.safe), "actors": 1}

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

    # --- one episode ----------------------------------------------------------------------------------
    def act(self, obs_ND: np.ndarray) -> dict[int, np.ndarray]:
        """The actions of every agent this process acts for, as float32 arrays (a discrete action as [index])."""
        if self.spec.decentralized:
            a = self.learner.act(obs_ND[self.agent])
            return {self.agent: np.atleast_1d(np.asarray(a, np.float32))}
        joint = self.learner.act_all(obs_ND)
        return {j: joint[j] for j in self.acting_for}

    def _step_outcome(self, episode: int, t: int, since: float):
        """The next step with this agent's reward and cost (the team mean for a central learner); ``OVERTAKEN`` once
        a later episode has begun (we fell behind, e.g. after a pause: waiting for the rest of this one would only
        delay joining the next)."""
        slot = self.link.steps.get((episode, t + 1))
        if slot is None or len(slot) < len(self.acting_for):
            # a later episode's start (which one Step, forged, can fake) counts only once our own next step is late
            late = time.monotonic() - since >= OVERTAKEN_GRACE_S
            return OVERTAKEN if late and any(e > episode and s == 0 for e, s in self.link.steps) else None
        if len(self.acting_for) == 1:
            step = slot[self.agent]
            return step, step.reward, step.cost
        steps = [slot[j] for j in self.acting_for]
        return steps[0], float(np.mean([s.reward for s in steps])), float(np.mean([s.cost for s in steps]))

    def run_episode(self, episode: int, first_step) -> tuple[dict[str, np.ndarray] | None, bool]:
        """Act through one episode. Returns its transitions (the complete prefix seen) and whether it was complete.
        The reward and cost are the agent's own, or the team mean for a central learner."""
        link = self.link
        obs_list, act_list, rew_list, cost_list, term_list = [first_step.obs], [], [], [], []
        step = first_step
        complete = True
        while not step.done:
            t = step.t
            t0 = trace.now() if trace.ON else 0.0
            for j, action in self.act(step.obs).items():
                if trace.ON:
                    trace.add("act", episode, t, t0)
                link.put_action(j, episode, t, action)
            since = time.monotonic()
            got = link.wait_for(lambda: self._step_outcome(episode, t, since),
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
        for key in [k for k in link.steps if k[0] <= episode]:
            del link.steps[key]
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
        return checkpoint.checkpoint_path(self.out, self.name)

    def save_checkpoint(self, next_episode: int) -> None:
        checkpoint.save(self.checkpoint_path(), {
            "learner": self.learner.state_dict(), "next_episode": next_episode, "name": self.name,
            "algo": self.spec.name, "counters": dict(self.counters),
            "replay": self.replay.recent(self.cfg.checkpoint_buffer_episodes) if self.replay is not None else None,
            "rng": self.rng.bit_generator.state})

    def load_checkpoint(self) -> None:
        """A restarted agent (same id, same run folder) continues from its last checkpoint."""
        path = self.checkpoint_path()
        if not path.exists():
            return
        try:
            state = checkpoint.load(path, name=self.name, algo=self.spec.name)
            self.learner.load_state_dict(checkpoint.to_arrays(state["learner"]) if self.spec.linear
                                         else state["learner"])
        except Exception as exc:  # noqa: BLE001 - a bad checkpoint must not be half-loaded silently
            raise Unrecoverable(f"cannot resume from {path}: {exc}") from None
        self.counters.update(state["counters"])
        if self.replay is not None and state.get("replay") is not None:
            self.replay.add_recent({k: v.numpy() for k, v in state["replay"].items()})
        self.rng.bit_generator.state = state["rng"]
        self.resumed_from = int(state["next_episode"])
        log.info("%s resumed from %s (episode %d, λ %.4f, α %.4f)", self.name, path, self.resumed_from,
                 self.learner.lam, self.learner.alpha)

    # --- start-up -------------------------------------------------------------------------------------
    def build(self, ack: Ack) -> None:
        """Size the learner from the served task's spec; a restarted process loads its checkpoint here."""
        if ack.n_agents != self.run.n_agents:
            raise Unrecoverable(f"env serves {ack.n_agents} agents, this run has {self.run.n_agents}")
        n = self.run.n_agents
        self.shapes = {"obs_dim": ack.obs_dim, "act_dim": ack.act_dim}
        try:
            self.learner = make_learner(self.spec, agent=self.agent, n_agents=n, obs_dim=ack.obs_dim,
                                        act_dim=ack.act_dim, n_actions=ack.n_actions, cfg=self.cfg,
                                        episode_length=self.run.episode_length,
                                        seed=self.run.seed * 7919 + max(self.agent, 0), linear_cfg=self.linear_cfg)
        except TaskMismatch as err:
            raise Unrecoverable(str(err)) from None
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
    def iterate(self, episode: int, first) -> dict:
        """One training iteration: play the episode, learn, one consensus round. Returns the CSV row."""
        link = self.link
        c0, t0 = time.process_time(), time.monotonic()   # CPU time of the whole process, Zenoh's threads too
        if self.spec.decentralized:
            self.prefetch_neighbours(episode)
        transitions, complete = self.run_episode(episode, first)
        self._vectors_now = None          # training changes them
        c1, t1 = time.process_time(), time.monotonic()
        stats = self.train(transitions)
        c2, t2 = time.process_time(), time.monotonic()
        report = self.consensus_round(episode) if self.spec.decentralized else RoundReport(seconds=0.0)
        self.last_report = report
        c3 = time.process_time()
        cpu = {"cpu_play_s": c1 - c0, "cpu_train_s": c2 - c1, "cpu_round_s": c3 - c2,
               "cpu_between_s": c0 - self._cpu_end}   # ready report, the wait for the next episode, the CSV row
        self._cpu_end = c3
        self.counters["episodes"] += 1
        self.counters["rounds_skipped_answers"] = link.skipped_answers
        ret = float(transitions["reward"].sum()) if transitions is not None else 0.0
        self.last_stats = {"lambda": self.learner.lam, "alpha": self.learner.alpha, "round_s": report.seconds,
                           "train_s": t2 - t1, "neighbours_missing": float(len(report.missing)),
                           "rejected": float(self.rejects.total()), **stats}
        inbound = {f"msgs_{kind}": link.received[kind] for kind in ("step", "params", "verdict")}
        return {"episode": episode, "return": ret, "complete": int(complete), "lambda": self.learner.lam,
                "alpha": self.learner.alpha, **stats, "act_s": t1 - t0, "train_s": t2 - t1,
                "round_s": report.seconds, "neighbours": ";".join(map(str, report.neighbours)),
                "received_from": ";".join(map(str, report.received_from)),
                "sent_to": ";".join(map(str, report.sent_to)), "missing": ";".join(map(str, report.missing)),
                "self_weight": report.self_weight, **self.counters, **self.rejects.as_dict(), **inbound,
                "wakeups": link.mailbox.blocked,
                "wakeups_idle": link.mailbox.idle_wakeups, **cpu, "buffer": len(self.replay) if self.replay is not None else 0}

    def run_forever(self) -> int:
        torch.set_num_threads(1)
        trace.start(self.name)
        session = open_session(self.net, name=self.name, agent=self.agent if self.agent >= 0 else None)
        log_file = None
        monitor = None
        try:
            self.link = link = AgentLink(session, run_id=self.rid, n_agents=self.run.n_agents, agent=self.agent,
                                         acting_for=self.acting_for, decentralized=self.spec.decentralized,
                                         rejects=self.rejects, shared_memory=self.net.shared_memory,
                                         episodes=self.run.episodes)
            signal.signal(signal.SIGTERM, lambda *_: setattr(link, "stopping", True))
            ack = self.ask(keys.env_spec(self.rid), ("spec",),
                           lambda b: self.read_spec(decode(b, Ack, self.rid, "env")),
                           self.net.start_timeout_s, per_try_s=2.0)
            if ack is None:
                raise Stopped(f"no env server answered within {self.net.start_timeout_s} s")
            if self.settings and ack.settings:
                differ = settings_differences(self.settings, json.loads(ack.settings))
                if differ:
                    raise Unrecoverable("this host's run settings differ from the env server's (launch every host with "
                                  "the same run flags, docs/multi-host.md): " + "; ".join(differ))
            self.build(ack)
            link.obs_shape = (self.run.n_agents, self.shapes["obs_dim"])
            link.skipped_answers = self.counters["rounds_skipped_answers"]   # a resumed agent's count goes on
            link.announce()
            log_file = CsvLog(self.out / f"{self.name}.csv")
            if self.agent >= 0:   # the central learner's view is the env server's
                monitor = StatsPublisher(session, keys.monitor(self.rid, "agent", self.agent), self.rid, self.agent)
            episode = link.current_episode = ack.episode
            while episode < self.run.episodes:
                first = self.wait_for_episode(episode, self.net.barrier_timeout_s + self.net.start_timeout_s)
                if first is None:
                    raise Stopped(f"no episode started within {self.net.start_timeout_s} s")
                episode = link.current_episode = first.episode
                for key in [k for k in link.steps if k[0] < episode]:
                    del link.steps[key]
                link.release_skipped_rounds(episode)   # joining later (restarted, paused): rounds before are not ours
                row = self.iterate(episode, first)
                log_file.write(row)
                if monitor is not None:
                    r = self.last_report
                    monitor.put(episode, row, neighbours=r.neighbours, arrived=r.arrived,
                                received_from=r.received_from, sent_to=r.sent_to)
                episode += 1
                if self.cfg.checkpoint_every and episode % self.cfg.checkpoint_every == 0:
                    self.save_checkpoint(episode)
            self.save_checkpoint(episode)
            self.wait_for_stop(episode)
            log.info("%s done: %d episodes, %d gradient steps, %d rounds, rejects %s, received %s, %d wake-ups",
                     self.name, self.counters["episodes"], self.counters["gradient_steps"], self.counters["rounds"],
                     dict(self.rejects.counts), dict(link.received), link.mailbox.blocked)
            return 0
        except Stopped as why:
            if self.link is not None and self.link.stopping:
                log.info("%s stopping: %s", self.name, why)
                if self.learner is not None:
                    self.save_checkpoint(self.counters["episodes"])
                return 0
            log.error("%s giving up: %s", self.name, why)
            return EXIT_UNRECOVERABLE if isinstance(why, Unrecoverable) else 2
        finally:
            if monitor is not None:
                monitor.close()
            if self.link is not None:
                self.link.close()
            session.close()
            if log_file:
                log_file.close()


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
