"""What a process tells the live monitor: the statistics it has already computed, on its own monitor key.

The put is for whoever listens (``python -m monitor``) and must cost the process nothing it could notice:
- nothing is encoded or sent while no subscriber matches the key (a monitor that is not running costs one
  matching-status check per episode);
- DROP congestion control: a slow, frozen or gone monitor makes the put drop, never wait;
- only scalar figures and link lists travel, never parameters.
"""
from __future__ import annotations

import logging
import math
import os
import socket
import time

import zenoh

from swarm_proto.messages import Stats, encode

log = logging.getLogger(__name__)
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_mb() -> float:
    """This process's resident memory in MB (0 where /proc is not there)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * _PAGE / 1e6
    except (OSError, ValueError, IndexError):
        return 0.0


def numeric(row: dict) -> dict[str, float]:
    """The finite numeric entries of a CSV row (empty cells, text and NaN stay home)."""
    out = {}
    for name, value in row.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            out[name] = float(value)
    return out


class StatsPublisher:
    def __init__(self, session: zenoh.Session, key: str, run_id: str, src: int | str):
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self.rid, self.src = run_id, src
        self.host, self.pid = socket.gethostname(), os.getpid()
        self.sent = 0

    def listening(self) -> bool:
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:  # noqa: BLE001 - a session on its way down: nobody to tell
            return False

    def put(self, episode: int, row: dict, *, neighbours=(), arrived=(), received_from=(), sent_to=()) -> None:
        """``row``: the figures of ``episode`` (non-numeric entries are left out); the process's CPU time and RSS
        are added as ``cpu_s`` and ``rss_mb``."""
        if not self.listening():
            return
        values = numeric(row)
        values.update(cpu_s=time.process_time(), rss_mb=rss_mb())
        msg = Stats(episode=int(episode), values=values, neighbours=[int(j) for j in neighbours],
                    arrived=[int(j) for j in arrived], received_from=[int(j) for j in received_from],
                    sent_to=[int(j) for j in sent_to], host=self.host, pid=self.pid)
        try:
            self._pub.put(encode(msg, self.rid, self.src))
            self.sent += 1
        except Exception as err:  # noqa: BLE001 - the monitor is optional: a failed put is never the process's failure
            log.debug("monitor put failed: %s", err)

    def close(self) -> None:
        self._pub.undeclare()

    undeclare = close   # so it goes in a process's list of declarations
