"""An agent node's side of the wire: one mailbox for everything it receives, declared publishers for what it says.

Inbound (all on ``keys.agent_inbox``, read by the main thread from one Zenoh FIFO channel, see
``swarm_transport.mailbox``): the per-agent Step of every step (observation, joint action, own reward and cost),
neighbours' pushed Params and their Verdicts, the env server's Control. Posted by Zenoh callbacks: liveliness of
the env server and of the other agents, replies to the node's two kinds of get (the task spec at start-up, the
round-k neighbours from the topology service).

Every message is validated here (``swarm_proto.messages.decode`` plus the checks that need this node's context);
a bad one is counted with its reason and dropped. What arrives for a consensus round that has not begun is kept
(decoded, bounded) until it begins; what arrives for a round this agent took no part in is answered with the
verdict "no link" at once, so the sender stops waiting for it.
"""
from __future__ import annotations

import logging
from collections import Counter
from typing import Any, Callable

import numpy as np
import zenoh
from zenoh.shm import GarbageCollect, ShmProvider

from agent_node.exits import Stopped
from swarm_proto import keys
from swarm_proto.messages import (Action, Control, Params, ProtocolError, Ready, Reject, RejectCounter, Step, Verdict,
                                  check_index, check_shape, decode, encode)
from swarm_proto.net import Deadline
from swarm_transport import BLOCK, Mailbox, trace
from swarm_transport.mailbox import SAMPLE

log = logging.getLogger("agent")
MAX_EARLY = 8   # parameter pushes and verdicts kept per sender for rounds not yet begun, at most
MAX_LATER_STARTS = 64  # first Steps (t = 0) kept of episodes beyond the next one (a paused agent rejoins at one)


class AgentLink:
    def __init__(self, session: zenoh.Session, *, run_id: str, n_agents: int, agent: int, acting_for: list[int],
                 decentralized: bool, rejects: RejectCounter, shared_memory: bool = False,
                 episodes: int | None = None):
        """``agent`` -1: the central learner, which acts for (and hears the steps of) every agent. ``shared_memory``:
        push parameters through one shared-memory buffer per round (the session must have it enabled)."""
        self.session, self.rid, self.n, self.agent = session, run_id, n_agents, agent
        self.episodes = episodes     # the run's length: no Step, Params or Verdict is of a later episode or round
        self.acting_for, self.rejects = list(acting_for), rejects
        me = agent if agent >= 0 else "*"
        self.mailbox = Mailbox(session, keys.agent_inbox(run_id, me),
                               keys.agent_wake(run_id, agent if agent >= 0 else "central"))
        self._agent_head = keys.head(run_id, "agent")
        self._decls: list = [session.liveliness().declare_subscriber(keys.alive(run_id, "env"),
                                                                     self.mailbox.callback("env_alive"), history=True)]
        if decentralized:
            self._decls.append(session.liveliness().declare_subscriber(keys.alive_agents(run_id),
                                                                       self.mailbox.callback("alive"), history=True))
        self._action_pubs = {j: session.declare_publisher(keys.env_action(run_id, j), congestion_control=BLOCK)
                             for j in self.acting_for}
        self._tokens: list = []
        self._shm = None
        self._shm_wanted = shared_memory
        self.stopping = False
        self.current_episode = 0
        self.obs_shape: tuple | None = None
        self.steps: dict[tuple[int, int], dict[int, Step]] = {}   # (episode, t) -> acting-for agent -> Step
        self.alive_agents: set[int] = set()
        self.env_tokens = 0          # env server liveliness tokens seen appear: one more is a (re)started env server
        self.env_alive = False
        self.exchange = None         # the ParameterExchange under way, if any
        self.last_round = -1         # the last round this agent took part in
        self.early: dict[tuple[int, int], list] = {}   # (round, sender) -> [Params | None, verdict | None]
        self.replies: dict[Any, list] = {}
        self.gets_done: set = set()
        self.received = Counter()    # inbound messages per kind (what the per-step and per-round counts assert)
        self.skipped_answers = 0

    # --- saying --------------------------------------------------------------------------------------------
    def announce(self) -> None:
        """Liveliness tokens, declared once the learner is built: from now on the env server waits for us."""
        self._tokens = [self.session.liveliness().declare_token(keys.alive(self.rid, "agent", j))
                        for j in self.acting_for]

    def put_action(self, j: int, episode: int, t: int, action: np.ndarray) -> None:
        t0 = trace.now() if trace.ON else 0.0
        self._action_pubs[j].put(encode(Action(episode=episode, t=t, action=action), self.rid, j))
        if trace.ON:
            trace.add("put_action", episode, t, t0)

    def put_ready(self, episode: int, stats: dict, digest: np.ndarray) -> None:
        for j in self.acting_for:
            self.session.put(keys.env_ready(self.rid, j), encode(Ready(episode=episode, stats=stats, digest=digest),
                                                                 self.rid, j), congestion_control=BLOCK)

    def put_params(self, neighbours: list[int], payload: bytes) -> None:
        """Push one round's encoded parameters to each of ``neighbours``. With shared memory the payload is copied
        once into a shared buffer and every put sends a reference to it (a 1 MB put then takes ~10 µs instead of
        waiting for its link to carry 1 MB); the buffer is freed when the last neighbour has read it."""
        data = self._shared(payload) if neighbours else payload
        for j in neighbours:
            self.session.put(keys.agent_params(self.rid, j, self.agent), data, congestion_control=BLOCK)

    def _shared(self, payload: bytes):
        if not self._shm_wanted:
            return payload
        try:
            if self._shm is None:   # room for a few rounds in flight (a slow reader holds its buffer a while)
                self._shm = ShmProvider.default_backend(max(4 * len(payload), 1 << 20))
            buf = self._shm.alloc(len(payload), GarbageCollect())
            buf[:] = payload
            return zenoh.ZBytes(buf)
        except Exception as err:  # noqa: BLE001 - pool full or no shared memory here: plain bytes still work
            log.debug("shared memory push not possible (%s); sending bytes", err)
            return payload

    def put_verdict(self, j: int, round_k: int, got: bool) -> None:
        self.session.put(keys.agent_verdict(self.rid, j, self.agent),
                         encode(Verdict(round=round_k, got=got), self.rid, self.agent), congestion_control=BLOCK)

    def get(self, selector: str, tag_key: Any, timeout_s: float) -> None:
        """A get whose replies land in ``replies[tag_key]``; ``tag_key`` joins ``gets_done`` when it ends."""
        self.replies[tag_key] = []
        self.gets_done.discard(tag_key)
        self.session.get(selector, self.mailbox.reply_handler("reply", tag_key), timeout=timeout_s,
                         congestion_control=BLOCK)

    # --- hearing ---------------------------------------------------------------------------------------
    def pump(self, timeout_s: float) -> bool:
        """Handle at most one inbound message or event; False if none came within the timeout."""
        item = self.mailbox.get(timeout_s)
        if item is None:
            return False
        tag, obj = item
        if tag == SAMPLE:
            self._on_sample(obj)
        elif tag == "reply":
            tag_key, reply = obj
            if tag_key in self.replies:
                self.replies[tag_key].append(reply)
        elif tag == "reply_done":
            self.gets_done.add(obj)
        elif tag == "env_alive":
            self.received["env_alive"] += 1
            self.env_alive = obj.kind == zenoh.SampleKind.PUT
            self.env_tokens += int(self.env_alive)
        elif tag == "alive":
            self._on_alive(obj)
        return True

    def wait_for(self, ready: Callable[[], Any], timeout_s: float, what: str):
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

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.received["alive"] += 1
        key = str(sample.key_expr)
        try:
            j = keys.parse_alive_agent(self.rid, key)
        except ValueError:
            return
        if j >= self.n:
            self.rejects.add(ProtocolError(Reject.SENDER, f"liveliness of agent {j} >= N"), key)
        elif sample.kind == zenoh.SampleKind.PUT:
            self.alive_agents.add(j)
        else:
            self.alive_agents.discard(j)
            if self.exchange is not None:
                self.exchange.gone(j)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            parts = key[len(self._agent_head):].split("/") if key.startswith(self._agent_head) else []
            leaf = parts[1] if len(parts) >= 2 else ""
            if leaf == "step" and len(parts) == 2:
                self._on_step(key, sample.payload.to_bytes())
            elif leaf in ("params", "verdict") and len(parts) == 3:
                try:
                    to, sender = keys.parse_pair_key(self.rid, key, leaf)
                except ValueError as err:
                    raise ProtocolError(Reject.SENDER, str(err)) from None
                check_index(sender, self.n, f"{leaf} sender")
                if to != self.agent:
                    raise ProtocolError(Reject.SENDER, f"{leaf} for agent {to}")
                self.received[leaf] += 1
                msg = decode(sample.payload.to_bytes(), Params if leaf == "params" else Verdict, self.rid, sender)
                if self.episodes is not None and msg.round >= self.episodes:
                    raise ProtocolError(Reject.FUTURE, f"{leaf} of round {msg.round}; the run has {self.episodes}")
                if leaf == "params":
                    self._on_params(sender, msg)
                else:
                    self._on_verdict(sender, msg)
            elif leaf == "control" and len(parts) == 2:
                self.received["control"] += 1
                msg = decode(sample.payload.to_bytes(), Control, self.rid, "env")
                if msg.command != "stop":
                    raise ProtocolError(Reject.FIELD, f"unknown control command {msg.command[:40]!r}")
                self.stopping = True
            else:
                raise ProtocolError(Reject.MSG_TYPE, "no message travels on this key")
        except ProtocolError as err:
            self.rejects.add(err, key)

    def _on_step(self, key: str, payload: bytes) -> None:
        self.received["step"] += 1
        try:
            agent = keys.parse_agent_key(self.rid, key, "step")
        except ValueError as err:
            raise ProtocolError(Reject.SENDER, str(err)) from None
        if agent not in self.acting_for:
            raise ProtocolError(Reject.SENDER, f"step for agent {agent}")
        msg = decode(payload, Step, self.rid, "env")
        if self.obs_shape is not None:
            check_shape(msg.obs, self.obs_shape, "obs")
        if msg.episode < self.current_episode:
            raise ProtocolError(Reject.STALE, f"step of episode {msg.episode} < {self.current_episode}")
        self._check_later_step(msg)
        slot = self.steps.setdefault((msg.episode, msg.t), {})
        if agent in slot:
            raise ProtocolError(Reject.DUPLICATE, f"step {msg.episode}/{msg.t} of agent {agent}")
        slot[agent] = msg
        if trace.ON:
            trace.add("got_step", msg.episode, msg.t)

    def _check_later_step(self, msg: Step) -> None:
        """Steps are kept for this episode and the next one. Of a later episode only its first Step is kept (an
        agent that was paused rejoins the run there), at most MAX_LATER_STARTS of them, and none of an episode
        past the end of the run: a forged Step from the future is a counted rejection, not a stored trap."""
        if self.episodes is not None and msg.episode >= self.episodes:
            raise ProtocolError(Reject.FUTURE, f"step of episode {msg.episode}; the run has {self.episodes}")
        if msg.episode <= self.current_episode + 1:
            return
        if msg.t != 0:
            raise ProtocolError(Reject.FUTURE, f"step {msg.episode}/{msg.t}, an episode not begun here "
                                               f"(now {self.current_episode})")
        later = sorted({e for e, t in self.steps if e > self.current_episode + 1})
        if msg.episode not in later and len(later) >= MAX_LATER_STARTS:
            if msg.episode < later[0]:
                raise ProtocolError(Reject.FUTURE, f"start of episode {msg.episode}: {MAX_LATER_STARTS} later "
                                                   "starts already kept")
            for key in [k for k in self.steps if k[0] == later[0]]:
                del self.steps[key]
            self.rejects.add(ProtocolError(Reject.FUTURE, f"dropped the start of episode {later[0]}: more than "
                                                          f"{MAX_LATER_STARTS} later starts"))

    def _on_params(self, sender: int, msg: Params) -> None:
        ex = self.exchange
        round_k = msg.round
        if ex is not None and round_k == ex.round:
            ex.offer(sender, msg)
        elif round_k > self.last_round and round_k >= self.current_episode:
            self._keep_early(round_k, sender, 0, msg)       # a round we have not begun yet
        elif round_k > self.last_round:
            # a round this agent takes no part in (it was restarted, or fell behind, and joined a later episode)
            self.put_verdict(sender, round_k, False)
            self.skipped_answers += 1
        else:
            raise ProtocolError(Reject.STALE, f"parameters of round {round_k}, last round {self.last_round}")

    def _on_verdict(self, sender: int, msg: Verdict) -> None:
        ex = self.exchange
        if ex is not None and msg.round == ex.round:
            ex.on_verdict(sender, msg.got)
        elif msg.round > self.last_round and (ex is None or msg.round > ex.round):
            self._keep_early(msg.round, sender, 1, msg.got)
        else:
            raise ProtocolError(Reject.STALE, f"verdict of round {msg.round}, last round {self.last_round}")

    def _keep_early(self, round_k: int, sender: int, slot: int, value: Any) -> None:
        """Keep what came for a round not begun yet, at most MAX_EARLY rounds per sender: when full, the farthest
        round goes (a real neighbour pushes for the round about to begin; only a forger writes far ahead)."""
        mine = [r for (r, s) in self.early if s == sender]
        if (round_k, sender) not in self.early and len(mine) >= MAX_EARLY:
            farthest = max(mine)
            if round_k >= farthest:
                raise ProtocolError(Reject.TOO_LARGE, f"more than {MAX_EARLY} rounds ahead from agent {sender}")
            del self.early[(farthest, sender)]
            self.rejects.add(ProtocolError(Reject.TOO_LARGE, f"dropped round {farthest} of agent {sender}: "
                                                             f"more than {MAX_EARLY} rounds ahead"))
        entry = self.early.setdefault((round_k, sender), [None, None])
        if entry[slot] is not None:
            raise ProtocolError(Reject.DUPLICATE, f"{('parameters', 'verdict')[slot]} of round {round_k} from {sender}")
        entry[slot] = value

    # --- rounds ----------------------------------------------------------------------------------------
    def begin_round(self, exchange) -> None:
        """Make ``exchange`` the round under way and hand it what came for it early."""
        self.exchange = exchange
        for (r, sender) in sorted(k for k in self.early if k[0] <= exchange.round):
            params, got = self.early.pop((r, sender))
            if r < exchange.round:
                continue
            try:
                if params is not None:
                    exchange.offer(sender, params)
                if got is not None:
                    exchange.on_verdict(sender, got)
            except ProtocolError as err:
                self.rejects.add(err, keys.agent_params(self.rid, self.agent, sender))

    def end_round(self) -> None:
        self.last_round = self.exchange.round
        self.exchange = None

    def release_skipped_rounds(self, episode: int) -> None:
        """Rounds before ``episode`` that this agent will never take part in: tell who pushed to us "no link"."""
        for (r, sender) in [k for k in self.early if k[0] < episode]:
            params, _ = self.early.pop((r, sender))
            if params is not None:
                self.put_verdict(sender, r, False)
                self.skipped_answers += 1

    # --- end ---------------------------------------------------------------------------------------------
    def close(self) -> None:
        for d in [*self._tokens, *self._action_pubs.values(), *self._decls]:
            d.undeclare()
        self.mailbox.close()
        self._shm = None   # its segment in /dev/shm goes with it (the process ends with os._exit)
