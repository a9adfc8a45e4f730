"""How a process's main thread receives: one Zenoh FIFO channel, read without a Python thread in between.

Every message addressed to a process lies under one key expression of its own (``keys.agent_inbox``,
``keys.env_inbox``, ``keys.topology_inbox``), so one subscriber with a ``FifoChannel`` receives all of them and
the main thread blocks in ``recv()``, which waits inside Zenoh without holding the GIL: one wake-up per message,
no callback, no ``queue.Queue``, no condition variable. Measured on 2 cores (NOTES-zenoh.md): ~180 µs of CPU per
agent-step this way against ~1 ms with callbacks feeding a queue.

What does not arrive as a sample on that key (query replies, liveliness changes, queries to a queryable) is
handed over by a Zenoh callback that appends it to a deque and rings the *doorbell*: an empty put on the
process's own wake key, delivered to its own subscriber only (``Locality.SESSION_LOCAL``). At most one ring is
outstanding, so a burst of events costs one wake-up. These events are rare (a few per episode).

``recv()`` has no timeout, so a ticker thread rings the doorbell once the main thread's deadline has passed. The
ticker sleeps until that deadline or for ``tick_s``, whichever comes first, and the main thread kicks it only when
it starts a wait that ends before the ticker's next wake-up: a wait of the step loop (seconds) costs the ticker
nothing, a short one ends on time, and no wait hangs.
"""
from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Any

import zenoh

SAMPLE = "sample"   # the tag of a message that arrived on the inbox key


class Mailbox:
    def __init__(self, session: zenoh.Session, key_expr: str, wake_key: str, *, capacity: int = 4096,
                 tick_s: float = 0.1):
        """``wake_key`` must lie inside ``key_expr``. ``capacity``: messages the channel holds before Zenoh blocks
        the sending peer's link (a backlog that large means the main thread has stopped reading)."""
        self._sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))
        self._bell = session.declare_publisher(wake_key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self.wake_key = wake_key
        self._events: deque = deque()
        self._rung = False
        self._deadline = 0.0          # when the main thread's current wait ends (0: not waiting)
        self._next_tick = 0.0         # when the ticker wakes next
        self._closed = False
        self._bell_lock = threading.Lock()   # a ring and the undeclare of the bell never overlap
        self._kick = threading.Event()
        self._tick_s = tick_s
        self.blocked = 0              # times the main thread found nothing and blocked: its wake-ups
        self.idle_wakeups = 0         # of which ended by the deadline, with no message or event
        self._ticker = threading.Thread(target=self._tick, name="mailbox-ticker", daemon=True)
        self._ticker.start()

    # --- any thread ----------------------------------------------------------------------------------------
    def post(self, tag: str, item: Any) -> None:
        """Hand ``(tag, item)`` to the main thread (from a Zenoh callback or another thread, never the main one:
        a ring into one's own full channel would wait on oneself)."""
        self._events.append((tag, item))
        self._ring()

    def callback(self, tag: str) -> zenoh.handlers.Callback:
        """A Zenoh handler that posts every item it receives, run on the receiving Zenoh thread."""
        return zenoh.handlers.Callback(lambda item: self.post(tag, item), indirect=False)

    def reply_handler(self, tag: str, key: Any) -> zenoh.handlers.Callback:
        """Handler for a get: posts ``(tag, (key, reply))`` per reply and ``(tag + "_done", key)`` at its end."""
        return zenoh.handlers.Callback(lambda reply: self.post(tag, (key, reply)),
                                       lambda: self.post(tag + "_done", key), indirect=False)

    def _ring(self) -> None:
        if self._rung:
            return
        with self._bell_lock:
            if not self._rung and not self._closed:
                self._rung = True
                self._bell.put(b"")

    def _tick(self) -> None:
        while not self._closed:
            t = time.monotonic()
            deadline = self._deadline
            if deadline and t >= deadline:
                self._deadline = 0.0
                self._ring()
                continue
            wake = min(deadline, t + self._tick_s) if deadline else t + self._tick_s
            self._next_tick = wake
            # the main thread sets its deadline, then reads _next_tick; we publish _next_tick, then read the deadline
            # again: one of the two sees the other, so a short wait never waits for a long tick
            later = self._deadline
            if later and later < wake:
                continue
            self._kick.wait(max(0.0, wake - t))
            self._kick.clear()

    # --- the main thread -------------------------------------------------------------------------------
    def get(self, timeout_s: float) -> tuple[str, Any] | None:
        """The next ``(tag, item)``: ``(SAMPLE, sample)`` for a message on the inbox key, or a posted event. None
        when the timeout passed (or, rarely, a ring came with nothing left to hand over: callers loop on their own
        deadline)."""
        if self._events:
            return self._events.popleft()
        sample = self._sub.try_recv()
        if sample is None:
            if timeout_s <= 0:
                return None
            self.blocked += 1
            self._deadline = deadline = time.monotonic() + timeout_s
            if deadline < self._next_tick:
                self._kick.set()
            sample = self._sub.recv()
            self._deadline = 0.0
        if str(sample.key_expr) == self.wake_key:
            self._rung = False        # before reading the events: a post after this rings again
            if self._events:
                return self._events.popleft()
            self.idle_wakeups += 1    # the ticker's ring at the deadline: woken by no message
            return None
        return SAMPLE, sample

    def close(self) -> None:
        with self._bell_lock:   # after this no thread rings again
            self._closed = True
            self._bell.undeclare()
        self._kick.set()
        self._ticker.join(timeout=1.0)
        self._sub.undeclare()


class Inbox:
    """A thread-safe queue fed by Zenoh callbacks, for processes whose latency does not matter (the topology
    service answers one query per agent per round). Callbacks only enqueue: a slow callback stalls the peer link."""

    def __init__(self) -> None:
        self._q: queue.Queue = queue.Queue()

    def callback(self, tag: str) -> zenoh.handlers.Callback:
        return zenoh.handlers.Callback(lambda item: self._q.put((tag, item)), indirect=False)

    def get(self, timeout_s: float) -> tuple[str, Any] | None:
        try:
            return self._q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None
