"""Environment server: serves one task (any PettingZoo ParallelEnv with per-agent ``infos[a]["cost"]``) as the
step clock of the swarm, and is the rendezvous the other processes connect to.

Per step it sends each agent one message on the agent's own key: the global observation (N×D), the joint action
that led to it and that agent's own reward and cost (no agent hears another's reward). It gathers the next actions
from its one mailbox and steps as soon as the last live agent's is in, or at the action timeout (a missing action
becomes the zero action, counted). Between episodes it holds the barrier: episode e+1 starts when every live agent
reported ready (or the barrier timeout passed). It never receives or holds parameters; agents' ready reports carry
scalar statistics and a small parameter sketch, from which it logs the consensus disagreement.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import os
import signal
import time
from collections import Counter
from pathlib import Path

import gymnasium
import numpy as np
from zenoh import SampleKind

from env_server.config import EnvConfig
from env_server.metrics import Summary, check_ready_report, count_rows, read_header
from swarm_proto import keys
from swarm_proto.config import RunConfig, read_section, shared_settings
from swarm_proto.messages import (Ack, Action, Control, ProtocolError, Ready, Reject, RejectCounter, check_shape,
                                  decode, encode, step_frames)
from swarm_proto.net import Deadline, NetConfig
from swarm_transport import BLOCK, DROP, Mailbox, exit_process, open_session, trace
from swarm_transport.mailbox import SAMPLE
from swarm_transport.stats import StatsPublisher
from swarm_tasks.contract import (all_agents, make_task, reset_seed, stack_observations, step_costs,
                                  step_rewards)

log = logging.getLogger("env")
# Per-step messages may be dropped when one agent's link is congested: the step clock must never wait on a frozen
# agent, and an agent that misses a step says so and skips the rest of that episode.
PER_STEP = DROP


class EnvServer:
    def __init__(self, run: RunConfig, net: NetConfig, env_cfg: EnvConfig, env=None, settings: dict | None = None):
        """``settings``: the run's shared settings (``shared_settings(config.json)``), sent to joining agents."""
        self.run, self.net, self.rid = run, net, run.run_id
        self.settings_json = json.dumps(settings, sort_keys=True) if settings else ""
        self.env = env if env is not None else make_task(run.task, run.n_agents, run.episode_length, env_cfg.task_kwargs)
        self.agents = list(self.env.possible_agents)
        if len(self.agents) != run.n_agents:
            raise ValueError(f"task has {len(self.agents)} agents, run has {run.n_agents}")
        self.obs_dim = int(np.prod(self.env.observation_space(self.agents[0]).shape))
        space = self.env.action_space(self.agents[0])
        self.n_actions = int(space.n) if isinstance(space, gymnasium.spaces.Discrete) else 0
        self.act_dim = 1 if self.n_actions else int(np.prod(space.shape))
        self.rejects = RejectCounter("env")
        self.stopping = False
        self.finishing = False     # SIGTERM in the episode loop: stop once the episode under way has ended
        self.in_loop = False
        self.actions: dict[tuple[int, int, int], np.ndarray] = {}   # (episode, t, agent) -> action
        self.ready: dict[int, dict[int, Ready]] = {}                   # episode -> agent -> report
        self.counted: dict[int, int] = {}   # agent -> the last episode whose barrier its ready report was counted in
        self.alive: set[int] = set()
        self.news = 0                      # actions stored and liveliness changes so far: what a wait looks at again
        self.received = Counter()          # messages received per kind, to show nothing else ever arrives
        self.max_payload = 0
        self.missing_actions = 0
        self.summary = Summary(run.n_agents)

    # --- inbound ------------------------------------------------------------------------------------------
    def pump(self, timeout_s: float) -> None:
        item = self.mailbox.get(timeout_s)
        if item is None:
            return
        tag, obj = item
        if tag == "alive":
            self.received[tag] += 1
            try:
                agent = keys.parse_alive_agent(self.rid, str(obj.key_expr))
            except ValueError:
                return
            if agent >= self.run.n_agents:   # a token for an agent this run does not have is never waited for
                self.rejects.add(ProtocolError(Reject.SENDER, f"liveliness of agent {agent} >= N"), str(obj.key_expr))
                return
            self.news += 1
            if obj.kind == SampleKind.PUT:
                self.alive.add(agent)
            else:
                self.alive.discard(agent)
                log.warning("agent %d left", agent)
            return
        if tag == "spec":
            self.received[tag] += 1
            with obj as query:   # the query ends when the block does, not when the object happens to be collected
                spec = dataclasses.replace(self.ack(), settings=self.settings_json)
                query.reply(keys.env_spec(self.rid), encode(spec, self.rid, "env"), congestion_control=BLOCK)
            return
        if tag != SAMPLE:
            return
        key = str(obj.key_expr)
        payload = obj.payload.to_bytes() if obj.payload is not None else b""
        self.max_payload = max(self.max_payload, len(payload))
        try:
            kind = key[len(self._env_head):].split("/", 1)[0] if key.startswith(self._env_head) else ""
            if kind not in ("action", "ready"):
                raise ProtocolError(Reject.MSG_TYPE, "no message travels on this key")
            self.received[kind] += 1
            try:
                agent = keys.parse_env_key(self.rid, key, kind)
            except ValueError as err:
                raise ProtocolError(Reject.SENDER, str(err)) from None
            if agent >= self.run.n_agents:
                raise ProtocolError(Reject.SENDER, f"agent {agent} >= N")
            if kind == "action":
                self._on_action(agent, decode(payload, Action, self.rid, agent))
            else:
                self._on_ready(agent, decode(payload, Ready, self.rid, agent))
        except ProtocolError as err:
            self.rejects.add(err, key)

    def _on_action(self, agent: int, msg: Action) -> None:
        check_shape(msg.action, (self.act_dim,), "action")
        slot = (msg.episode, msg.t, agent)
        if slot in self.actions:
            raise ProtocolError(Reject.DUPLICATE, f"action {slot}")
        if (msg.episode, msg.t) < self.clock:
            raise ProtocolError(Reject.STALE, f"action for {msg.episode}/{msg.t}, now {self.clock}")
        self.actions[slot] = msg.action      # clipped with the whole joint action in ``gather``
        self.news += 1
        if trace.ON:
            trace.add("got_action", *slot)

    def _on_ready(self, agent: int, msg: Ready) -> None:
        """Agents put their ready report again until the episode starts, so repeats are normal: one for an episode
        whose barrier already counted this agent is ignored. A report for an episode already under way, from an
        agent not counted for it (restarted, resumed, or late), makes it ready for the next one."""
        if not 0 <= msg.episode <= self.run.episodes:
            raise ProtocolError(Reject.RANGE, f"ready for episode {msg.episode}; the run has {self.run.episodes}")
        too_large = check_ready_report(msg)
        if msg.episode <= self.counted.get(agent, -1):
            return
        if too_large:   # counted once per such report received (it is put again every second until its episode starts)
            self.rejects.add(ProtocolError(Reject.RANGE, f"agent {agent}'s {too_large[0]} = "
                                                         f"{msg.stats[too_large[0]]:.3g} left out of the metrics"))
            msg = dataclasses.replace(msg, stats={k: v for k, v in msg.stats.items() if k not in too_large})
        episode = max(msg.episode, self.next_episode)
        self.ready.setdefault(episode, {})[agent] = msg

    def ack(self) -> Ack:
        return Ack(episode=self.next_episode, n_agents=self.run.n_agents, obs_dim=self.obs_dim, act_dim=self.act_dim,
                   n_actions=self.n_actions)

    def wait_until(self, done, timeout_s: float) -> bool:
        deadline = Deadline(timeout_s)
        while not done():
            if self.stopping or deadline.expired():
                return done()
            self.pump(min(deadline.left(), 0.2))
        return True

    # --- the episode loop -----------------------------------------------------------------------------
    def first_barrier(self, done: int) -> tuple[int, dict[int, Ready]]:
        """Before the first episode of this process (a fresh run, a resumed one, or a restarted server), wait for
        all N agents; start at the latest episode any of them is ready for (agents that lived through a server
        restart already finished the episode it interrupted)."""
        def latest() -> dict[int, Ready]:
            out: dict[int, Ready] = {}
            for e in sorted(self.ready):
                if e >= done:
                    out.update(self.ready[e])
            return out
        self.next_episode = done
        self.wait_until(lambda: len(latest()) == self.run.n_agents, self.net.start_timeout_s)
        reports = latest()
        start = max([done, *(e for e in self.ready if self.ready[e])])
        for e in [e for e in self.ready if e <= start]:
            del self.ready[e]
        for agent in reports:
            self.counted[agent] = start
        self.first_episode = start
        return start, reports

    def barrier(self, episode: int, timeout_s: float) -> dict[int, Ready]:
        """Wait until every live agent that played the last episode to its end is ready for ``episode``. Not waited
        for: a dead agent, and one that missed a step (paused, cut off, restarted): it rejoins by itself at the
        episode it finds under way, and waiting for it could only wait out its own step timeout."""
        expected = set(self.playing) - self.lagging

        def all_in() -> bool:
            got = self.ready.get(episode, {})
            return len(got) >= 1 and (self.alive & expected) <= set(got)
        self.wait_until(all_in, timeout_s)
        for e in [e for e in self.ready if e < episode]:   # reports for episodes already gone
            del self.ready[e]
        reports = self.ready.pop(episode, {})
        for agent in reports:
            self.counted[agent] = episode
        return reports

    def gather(self, episode: int, t: int) -> tuple[np.ndarray, int]:
        """The joint action of step t. An agent that missed a step is not waited for again this episode (it
        rejoins at the next one), so a frozen or lagging agent costs at most one action timeout per episode, and
        a dead one (its liveliness token gone) none."""
        t0 = trace.now() if trace.ON else 0.0
        if t == 0:
            self.lagging: set[int] = set()
        expected = [i for i in self.playing
                    if (i in self.alive or episode == self.first_episode) and i not in self.lagging]
        # an agent whose liveliness token goes away while we wait (killed) is not waited for any longer
        waiting = set(expected)
        looked_at = -1

        def all_in() -> bool:
            nonlocal looked_at
            if self.news == looked_at:     # no action came and no agent left since the last look
                return False
            looked_at = self.news
            for i in list(waiting):
                if (episode, t, i) in self.actions or (i not in self.alive and episode != self.first_episode):
                    waiting.discard(i)
            return not waiting
        self.wait_until(all_in, self.net.action_timeout_s)
        self.lagging.update(i for i in expected if (episode, t, i) not in self.actions)
        joint = np.zeros((self.run.n_agents, self.act_dim), np.float32)
        missing = 0
        for i in range(self.run.n_agents):
            a = self.actions.pop((episode, t, i), None)
            if a is None:
                missing += 1
            else:
                joint[i] = a
        # into the action space, for all N at once: a discrete index rounded into [0, n_actions), else [-1, 1]
        if self.n_actions:
            np.clip(np.round(joint, out=joint), 0, self.n_actions - 1, out=joint)
        else:
            np.clip(joint, -1.0, 1.0, out=joint)
        if trace.ON:
            trace.add("gather", episode, t, t0)
        return joint, missing

    def env_action(self, action: np.ndarray):
        return int(action[0]) if self.n_actions else action

    def publish(self, episode: int, t: int, obs: np.ndarray, joint: np.ndarray | None, rewards, costs, done: bool,
                terminated: bool) -> None:
        """One Step per agent, on its own key, with its own reward and cost (one frame laid out for all N)."""
        t0 = trace.now() if trace.ON else 0.0
        frames = step_frames(episode, t, obs, joint, rewards, costs, done, terminated, self.rid)
        for pub, frame in zip(self.step_pubs, frames):
            pub.put(frame)
        if trace.ON:
            trace.add("put_step", episode, t, len(frames[0]), t0)

    def play_episode(self, episode: int) -> dict:
        obs, _ = self.env.reset(seed=reset_seed(self.run.seed, episode))
        self.clock = (episode, 0)
        n = self.run.n_agents
        self.publish(episode, 0, stack_observations(obs, self.agents), None, [0.0] * n, [0.0] * n, False, False)
        returns = np.zeros(n)
        costs = np.zeros(n)
        missing = 0
        t = 0
        for t in range(self.run.episode_length):
            joint, miss = self.gather(episode, t)
            missing += miss
            t0 = trace.now() if trace.ON else 0.0
            obs, rew, term, trunc, infos = self.env.step({a: self.env_action(joint[i]) for i, a in enumerate(self.agents)})
            if trace.ON:
                trace.add("envstep", episode, t, t0)
            r = step_rewards(rew, self.agents)
            c = step_costs(infos, self.agents)
            returns += r
            costs += c
            terminated = all_agents(term)
            done = terminated or t + 1 == self.run.episode_length or all_agents(trunc)
            self.clock = (episode, t + 1)
            self.publish(episode, t + 1, stack_observations(obs, self.agents), joint, r, c, done, terminated)
            if done:
                break
        for slot in [s for s in self.actions if s[:2] <= (episode, t)]:
            del self.actions[slot]
        self.missing_actions += missing
        return {"team_return": float(returns.mean()), "team_cost": float(costs.mean()), "steps": t + 1,
                "missing_actions": missing}

    def _on_sigterm(self, *_) -> None:
        """In the episode loop, the first SIGTERM lets the episode under way finish (its row written, every agent
        ready for the next one) before the stop; a second one, or one at any other time, stops at once."""
        if self.in_loop and not self.finishing:
            self.finishing = True
        else:
            self.stopping = True

    def serve(self) -> int:
        signal.signal(signal.SIGTERM, self._on_sigterm)
        trace.start("env_server")
        out = Path(self.run.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.session = open_session(self.net, name="env_server", is_rendezvous=True)
        self._env_head = keys.head(self.rid, "env")
        decls = []
        self.mailbox = None
        self.next_episode = 0
        self.first_episode = 0
        self.clock = (-1, 0)
        self.playing: list[int] = []
        self.lagging: set[int] = set()
        rid = self.rid
        status = 2
        try:
            self.mailbox = Mailbox(self.session, keys.env_inbox(rid), keys.env_wake(rid))
            self.step_pubs = [self.session.declare_publisher(keys.agent_step(rid, i), congestion_control=PER_STEP)
                              for i in range(self.run.n_agents)]
            decls += self.step_pubs
            decls.append(self.session.declare_queryable(keys.env_spec(rid), self.mailbox.callback("spec")))
            decls.append(self.session.liveliness().declare_subscriber(keys.alive_agents(rid),
                                                                       self.mailbox.callback("alive"), history=True))
            decls.append(self.session.liveliness().declare_token(keys.alive(rid, "env")))
            monitor = StatsPublisher(self.session, keys.monitor(rid, "env"), rid, "env")
            decls.append(monitor)
            log.info("env server up (pid %d) on %s: task %s, N=%d, obs %d, act %d", os.getpid(), self.net.rendezvous,
                     self.run.task, self.run.n_agents, self.obs_dim, self.act_dim)
            metrics_path = out / "metrics.csv"
            done = count_rows(metrics_path) if self.run.resume else 0
            start, reports = self.first_barrier(done)
            if not reports:
                log.error("no agent reported ready within %.0f s", self.net.start_timeout_s)
                return 2
            if start:
                log.info("continuing at episode %d (%d logged)", start, done)
            header = read_header(metrics_path) if done else None
            with open(metrics_path, "a" if done else "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore") if header else None
                self.in_loop = True
                for episode in range(start, self.run.episodes):
                    if self.finishing:
                        break
                    self.playing = sorted(reports)
                    self.next_episode = episode + 1   # what a process (re)joining now is told to be ready for
                    t0 = time.monotonic()
                    row = {"episode": episode, **self.play_episode(episode)}
                    t1 = time.monotonic()
                    reports = self.barrier(episode + 1, self.net.barrier_timeout_s)
                    if self.stopping or (self.finishing and set(reports) != set(self.playing)):
                        # (asked to stop, and an agent left during the episode, e.g. SIGTERM to the whole process
                        # group: its checkpoint is of the episode before, so the row is not written either)
                        self.stopping = True
                        break
                    row.update(self.summary.summarise(reports, t1 - t0, time.monotonic() - t0, self.rejects.total()))
                    if writer is None:
                        writer = csv.DictWriter(fh, fieldnames=list(row), extrasaction="ignore")
                        writer.writeheader()
                    writer.writerow(row)
                    fh.flush()
                    monitor.put(episode, {**row, **self.rejects.as_dict()})
                    if not reports:
                        log.error("no agent reported ready after episode %d", episode)
                        return 2
            if self.finishing and not self.stopping:
                log.info("stopped after episode %d, as asked", self.next_episode - 1)
            stop = encode(Control(command="stop", episode=self.next_episode), rid, "env")
            for key in (keys.agent_control(rid, "*"), keys.topology_control(rid)):
                self.session.put(key, stop, congestion_control=BLOCK)
            log.info("env server done: %d episodes, %d missing actions, received %s, largest payload %d B, "
                     "rejects %s", self.next_episode, self.missing_actions, dict(self.received), self.max_payload,
                     dict(self.rejects.counts))
            status = 0
            return 0
        finally:
            # written however the server ends (a failed start or barrier too), so an operator sees its counters
            try:
                (out / "env_server.json").write_text(json.dumps({
                    "pid": os.getpid(), "episodes": self.next_episode, "missing_actions": self.missing_actions,
                    "received": dict(self.received), "wakeups": self.mailbox.blocked if self.mailbox else 0,
                    "max_payload_bytes": self.max_payload, "rejects": self.rejects.as_dict(),
                    "status": "done" if status == 0 else "failed"}, indent=2, sort_keys=True))
            except OSError as err:
                log.error("could not write env_server.json: %s", err)
            for d in decls:
                d.undeclare()
            if self.mailbox is not None:
                self.mailbox.close()
            self.session.close()

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m env_server", description=__doc__)
    parser.add_argument("--config", required=True, type=Path, help="the run's config.json")
    parser.add_argument("--resume", action="store_true", help="continue the run folder's metrics (a restart)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s env %(levelname)s %(message)s")
    run = read_section(args.config, "run", RunConfig)
    run.resume = run.resume or args.resume
    net = read_section(args.config, "net", NetConfig)
    env_cfg = read_section(args.config, "env", EnvConfig)
    return EnvServer(run, net, env_cfg, settings=shared_settings(args.config)).serve()


if __name__ == "__main__":
    exit_process(main())
