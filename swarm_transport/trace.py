"""Per-step trace stamps of the env server and the agents, off unless ``DPDAC_TRACE`` names a folder.

The variable is read once, when this module is first imported; with it unset every hook in the system's code
is one ``if trace.ON`` that is false. With it set, the env server and each agent record, on the
CLOCK_MONOTONIC clock every process of the machine shares (so stamps of different processes subtract):

* ``put_step`` (episode, t, bytes, t0, t1): the env server publishing step t's frames;
* ``got_action`` (episode, t, agent, time): an action accepted by the env server's main thread;
* ``gather`` (episode, t, t0, t1): the env server waiting for the joint action of step t;
* ``envstep`` (episode, t, t0, t1): the env's own ``step``;
* ``got_step`` (episode, t, time): a Step accepted by an agent's main thread;
* ``act`` (episode, t, t0, t1): the agent's actor picking its action;
* ``put_action`` (episode, t, t0, t1): the agent publishing it.

At exit each traced process writes ``<folder>/<role>_<pid>.json`` (``bench/probe.py`` reads them).
"""
from __future__ import annotations

import atexit
import json
import os
import time

ENV = "DPDAC_TRACE"
FOLDER = os.environ.get(ENV) or None
ON = FOLDER is not None
KINDS = ("put_step", "got_action", "gather", "envstep", "got_step", "act", "put_action")
now = time.monotonic
REC: dict[str, list] = {k: [] for k in KINDS}
_role: list[str] = []


def add(kind: str, *values) -> None:
    """Append ``(*values, now)`` to the record ``kind`` (call only under ``if trace.ON``)."""
    REC[kind].append((*values, now()))


def start(role: str) -> None:
    """Name this process in its trace file and write the file at exit (once; nothing when tracing is off)."""
    if not ON or _role:
        return
    _role.append(role)
    os.makedirs(FOLDER, exist_ok=True)
    atexit.register(_dump)


def _dump() -> None:
    path = os.path.join(FOLDER, f"{_role[0]}_{os.getpid()}.json")
    try:
        with open(path + ".tmp", "w") as fh:
            json.dump({"role": _role[0], "pid": os.getpid(), **REC}, fh)
        os.replace(path + ".tmp", path)
    except OSError:
        pass
