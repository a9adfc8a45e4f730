"""Agent node: one OS process per agent, with its own replay buffer, networks, λ_i and α_i.

Each iteration (DESIGN section 2): act every step of an episode on the one Step message the env server sends this
agent per step, store the transitions, do the gradient step(s) of (13)-(16), then consensus round k = episode:
push the parameters to the round-k neighbours (known since the start of the episode, from the topology service),
collect theirs and mix (``exchange.ParameterExchange``), and report ready for the next episode.

The parts: ``link`` (the wire: mailbox, validation, publishers), ``playing`` (one episode), ``rounds`` (one
consensus round; ``exchange`` the exchange itself), ``checkpoint``, ``factory`` (the learner of an algorithm),
``csvlog``, ``exits``; this file keeps the loop.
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
from agent_node.csvlog import CsvLog
from agent_node.exchange import RoundReport
from agent_node.exits import EXIT_UNRECOVERABLE, Stopped, Unrecoverable
from agent_node.factory import TaskMismatch, make_learner
from agent_node.link import AgentLink
from agent_node.playing import EpisodePlay
from agent_node.replay import EpisodeReplay
from agent_node.rounds import ConsensusRounds
from swarm_proto import keys
from swarm_proto.config import RunConfig, read_section, settings_differences, shared_settings
from swarm_proto.messages import Ack, ProtocolError, Reject, RejectCounter, decode
from swarm_proto.net import Deadline, NetConfig
from swarm_transport import exit_process, open_session, trace
from swarm_transport.stats import StatsPublisher

log = logging.getLogger("agent")
RETRY_S = 0.02          # pause before re-asking a queryable that was not (yet) reachable

__all__ = ["AgentNode", "Stopped", "main"]


class AgentNode(EpisodePlay, ConsensusRounds):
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
        self.segments: checkpoint.ReplaySegments | None = None   # the buffer's files beside the checkpoint
        self.shapes: dict[str, tuple] = {}
        self.last_stats: dict[str, float] = {}
        self.resumed_from = -1
        self._sketch = None   # the digest's Sketch, made at the first ready report (ConsensusRounds.digest)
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

    @property
    def lambda_max(self) -> float:
        """The upper end of Γ_λ: the linear algorithm's own, else the learner's."""
        return self.linear_cfg.lambda_max if self.spec.linear and self.linear_cfg else self.cfg.lambda_max

    def model_counts(self) -> dict[str, int]:
        """What this process holds, in Table 1's terms (a double-Q reward critic counts as one critic)."""
        counts = getattr(self.learner, "model_counts", None)
        return counts() if counts else {"reward_critics": 1, "cost_critics": int(self.spec.safe), "actors": 1}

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
            stats = self.learner.update(self.replay.sample(self.cfg.batch_size, self.rng,
                                                           starts=self.cfg.dual_states == "start"))
            self.counters["gradient_steps"] += 1
        return stats

    # --- checkpoints ----------------------------------------------------------------------------------
    def checkpoint_path(self) -> Path:
        return checkpoint.checkpoint_path(self.out, self.name)

    def save_checkpoint(self, next_episode: int, finished: bool = False) -> None:
        """The learner, counters and RNG. The replay buffer: while the run is unfinished, whole, by appending what
        came since the last checkpoint to its segment files first (``replay_end`` says how far they go); once the
        run is finished, its latest ``checkpoint_buffer_episodes`` episodes inside the checkpoint, and the
        segments are removed after it is written."""
        state = {"learner": self.learner.state_dict(), "next_episode": next_episode, "name": self.name,
                 "algo": self.spec.name, "counters": dict(self.counters), "replay": None,
                 "rng": self.rng.bit_generator.state}
        if self.replay is not None and finished:
            state["replay"] = self.replay.recent(self.cfg.checkpoint_buffer_episodes)
        elif self.replay is not None:
            state["replay_end"] = self.segments.write(self.replay)
        checkpoint.save(self.checkpoint_path(), state)
        if self.replay is not None and finished:
            self.segments.remove()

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
        if self.replay is not None and state.get("replay") is not None:    # a finished run, extended
            self.replay.add_recent({k: v.numpy() for k, v in state["replay"].items()})
        elif self.replay is not None and "replay_end" in state:
            end = int(state["replay_end"])
            loaded = self.segments.load(self.replay, end)
            if loaded < min(end, self.replay.slots):
                log.warning("%s: the replay segments in %s hold %d of the buffer's %d episodes", self.name,
                            self.segments.folder, loaded, min(end, self.replay.slots))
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
            self.segments = checkpoint.ReplaySegments(self.checkpoint_path().with_suffix(".replay"))
        self.shapes["vectors"] = {k: v.shape for k, v in self.learner.consensus_vectors().items()}
        # warm up before the clock starts; before the checkpoint, so that a resumed agent's noise stream goes on
        # exactly where it stopped
        self.act(np.zeros((n, ack.obs_dim), np.float32))
        self.load_checkpoint()
        models = self.out / "models"
        models.mkdir(exist_ok=True)
        (models / f"{self.name}.json").write_text(json.dumps({
            "algo": self.spec.name, "acting_for": self.acting_for, **self.model_counts(),
            "consensus_parameters": {k: int(np.prod(v)) for k, v in self.shapes["vectors"].items()}}, indent=2))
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
            self.save_checkpoint(episode, finished=True)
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
