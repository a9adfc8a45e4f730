"""Playing one episode, as an agent node does it: report ready and wait for the episode to begin, act on every Step
the env server sends, and hand back the transitions seen (``EpisodePlay``, a part of ``node.AgentNode``)."""
from __future__ import annotations

import time

import numpy as np

from agent_node.exits import Stopped
from swarm_proto.messages import ProtocolError, Reject
from swarm_transport import trace

OVERTAKEN = object()    # a later episode started while we waited for a step of this one
OVERTAKEN_GRACE_S = 0.5   # how long the next step may be late before a later episode's start counts as overtaking
READY_RESEND_S = 1.0    # a ready report is put again this often until its episode starts (a lost put costs 1 s)


class EpisodePlay:
    """The episode side of ``AgentNode``: uses its ``link``, ``learner``, ``spec``, ``net``, ``run``, ``shapes``,
    ``acting_for``, ``counters``, ``rejects``, ``last_stats`` and ``digest()``."""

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
