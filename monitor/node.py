"""The monitor's side of the run's Zenoh network: it joins as one more peer, hears and never says.

What it declares (and nothing else): one subscriber on ``dpdac/<run>/monitor/**`` (the ``Stats`` the processes
put; never parameters, actions, steps or ready reports), one liveliness subscriber on ``dpdac/<run>/alive/**``,
and a get on the env server's spec queryable until it answers (the run's shared settings: N, episodes, b̄, the
graph's seed and density).

It never blocks a publisher: the Zenoh callbacks (samples and liveliness changes) only append to a bounded deque
(oldest dropped and counted when a burst outruns the reader) and ring an Event; one thread of ours decodes and
aggregates, so no Zenoh thread ever waits for the lock the web server reads the state under. The processes put
with DROP congestion control, so even a frozen monitor process costs them nothing but dropped puts.
"""
from __future__ import annotations

import csv
import io
import json
import logging
import threading
import time
from collections import deque
from pathlib import Path

import zenoh

from monitor.state import MonitorState
from swarm_proto import keys
from swarm_proto.messages import Ack, ProtocolError, Reject, decode
from swarm_proto.net import NetConfig
from swarm_transport import open_session

log = logging.getLogger("monitor")
BACKLOG = 4096          # samples held for the reader thread, at most
SPEC_RETRY_S = 1.0      # how often the env server is asked for the settings until it answers
FAULTS_POLL_S = 0.25    # how often faults.csv is read for new rows


class MonitorNode:
    def __init__(self, state: MonitorState, net: NetConfig, faults_path: Path | None = None):
        self.state, self.net, self.faults_path = state, net, faults_path
        self.rid = state.rid
        self._queue: deque = deque()
        self._ring = threading.Event()
        self._closing = threading.Event()
        self.dropped = 0
        self._decls: list = []
        self._threads: list[threading.Thread] = []
        self.session: zenoh.Session | None = None

    def start(self) -> None:
        self.session = session = open_session(self.net, name="monitor")
        self._decls.append(session.declare_subscriber(
            keys.monitor_all(self.rid), zenoh.handlers.Callback(self._enqueue, indirect=False)))
        self._decls.append(session.liveliness().declare_subscriber(
            keys.alive_all(self.rid), zenoh.handlers.Callback(self._on_alive, indirect=False), history=True))
        for target in (self._read, self._ask_settings, self._tail_faults):
            thread = threading.Thread(target=target, name=f"monitor-{target.__name__}", daemon=True)
            thread.start()
            self._threads.append(thread)

    # --- Zenoh's threads: only enqueue -------------------------------------------------------------------------
    def _enqueue(self, sample: zenoh.Sample) -> None:
        self._post(("stats", str(sample.key_expr), sample.payload.to_bytes() if sample.payload is not None else b""))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._post(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _post(self, item: tuple) -> None:
        if len(self._queue) >= BACKLOG:
            self._queue.popleft()
            self.dropped += 1
            if self.dropped == 1:
                log.warning("monitor: more than %d samples waiting; dropping the oldest", BACKLOG)
        self._queue.append(item)
        self._ring.set()

    # --- our threads ---------------------------------------------------------------------------------------
    def _read(self) -> None:
        while not self._closing.is_set():
            self._ring.wait(0.5)
            self._ring.clear()
            while self._queue:
                kind, key, value = self._queue.popleft()
                if kind == "stats":
                    self.state.on_sample(key, value, time.monotonic())
                else:
                    self.state.on_alive(key, value, time.monotonic())

    def _ask_settings(self) -> None:
        while not self._closing.is_set() and self.state.settings is None:
            try:
                for reply in self.session.get(keys.env_spec(self.rid), timeout=2.0):
                    if reply.ok is None:
                        continue
                    try:
                        ack = decode(reply.ok.payload.to_bytes(), Ack, self.rid, "env")
                        settings = json.loads(ack.settings) if ack.settings else None
                    except (ProtocolError, ValueError) as err:
                        reason = err if isinstance(err, ProtocolError) else ProtocolError(Reject.FIELD, str(err))
                        self.state.rejects.add(reason, keys.env_spec(self.rid))
                        continue
                    if settings is not None:
                        self.state.on_settings(settings)
                        log.info("monitor: the env server's settings are in (N = %s)", self.state.n_agents)
                        break
            except Exception as err:  # noqa: BLE001 - the session closing under us, or no route yet: ask again
                log.debug("spec query failed: %s", err)
            self._closing.wait(SPEC_RETRY_S)

    def _tail_faults(self) -> None:
        """faults.csv is written by the launcher of this host (a row per injected fault, death and restart)."""
        if self.faults_path is None:
            return
        offset, header = 0, None
        while not self._closing.wait(FAULTS_POLL_S):
            try:
                with open(self.faults_path, "rb") as fh:
                    fh.seek(offset)
                    chunk = fh.read()
            except OSError:
                continue
            complete = chunk[:chunk.rfind(b"\n") + 1]
            offset += len(complete)
            for line in complete.decode(errors="replace").splitlines():
                fields = next(csv.reader(io.StringIO(line)), [])
                if header is None:
                    header = fields
                    continue
                self.state.on_fault(dict(zip(header, fields)))

    def close(self) -> None:
        self._closing.set()
        self._ring.set()
        for d in self._decls:
            d.undeclare()
        for thread in self._threads:
            thread.join(timeout=3.0)
        if self.session is not None:
            self.session.close()
