"""The one place that opens Zenoh sessions.

How the processes meet: the env server listens on a known endpoint (``NetConfig.rendezvous``); the topology
service and the agents connect to it and also listen on a port of their own, so gossip scouting gives
every pair of agents a direct link. Multicast scouting is off unless asked for; every node sets the same
explicit lease, because a frozen peer is only noticed after about one lease, and all our timeouts are
chosen below it. A user's own Zenoh config file (``zenoh_config``) takes precedence: any key it sets to a
value other than Zenoh's default is kept as the user wrote it. The files it names (TLS keys and certificates, a
password dictionary) may be given relative to the config file itself, so a folder of configs and certificates
works wherever it is copied to (``launch/make_certs.py`` writes them so).
"""
from __future__ import annotations

import json
import logging
import os
from typing import Any

import zenoh

from swarm_proto.net import NetConfig

log = logging.getLogger(__name__)
DATA_QUEUE_BATCHES = 16   # the most batches Zenoh's config documentation allows one priority's queue


def _with_port(endpoint: str, port: int) -> str:
    """``tcp/10.0.0.2:0`` -> ``tcp/10.0.0.2:<port>`` (endpoint metadata after '#' is kept)."""
    locator, hash_, meta = endpoint.partition("#")
    head, _, _ = locator.rpartition(":")
    return f"{head}:{port}{hash_}{meta}"


# keys of a Zenoh config that name files; relative ones are taken relative to the config file
FILE_KEYS = tuple(f"transport/link/tls/{k}" for k in (
    "root_ca_certificate", "listen_private_key", "listen_certificate", "connect_private_key",
    "connect_certificate")) + ("transport/auth/usrpwd/dictionary_file",)


def load_config_file(path: str) -> zenoh.Config:
    """``path`` as a zenoh.Config, with the files it names made absolute (relative to the file's folder).
    ValueError naming the file if it is missing or not a valid Zenoh config."""
    if not os.path.isfile(path):
        raise ValueError(f"zenoh config file {path} does not exist")
    try:
        conf = zenoh.Config.from_file(path)
    except Exception as err:    # noqa: BLE001 - zenoh raises ZError, which names no file
        raise ValueError(f"zenoh config file {path}: {err}") from None
    folder = os.path.dirname(os.path.abspath(path))
    for key in FILE_KEYS:
        value = json.loads(conf.get_json(key))
        if isinstance(value, str) and value and not os.path.isabs(value):
            conf.insert_json5(key, json.dumps(os.path.join(folder, value)))
    return conf


def zenoh_config(net: NetConfig, *, is_rendezvous: bool, name: str = "", agent: int | None = None) -> zenoh.Config:
    ours: dict[str, Any] = {
        "mode": "peer",
        "scouting/multicast/enabled": net.multicast,
        "scouting/gossip/enabled": True,
        "transport/link/tx/lease": net.lease_ms,
        "transport/shared_memory/enabled": net.shared_memory,
        # only the parameter pushes go through shared memory, explicitly (agent_node/link.py): no implicit copy of
        # every message above 3 kB into a 16 MiB pool per session
        "transport/shared_memory/transport_optimization/enabled": False,
        # room for a whole 1 MB parameter push in each link's data queue (16 batches of 64 KB; Zenoh's default is
        # 2): a BLOCK put then returns once copied instead of waiting for the link to carry all but 128 KB. Over TCP
        # alone (shared memory off) this took the N = 10 round from 93 to 87 ms (median of 5 and 7 runs,
        # docs/performance.md). Batches are allocated lazily: a link that never queues a large message never has them
        "transport/link/tx/queue/size/data": DATA_QUEUE_BATCHES,
        "connect/retry": {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2},
        # a put or reply that blocks on a frozen peer closes that link after this long (Zenoh's default is 5 s
        # per message), so no sender waits on a paused neighbour much past the round timeout
        "transport/link/tx/queue/congestion_control/block/wait_before_close":
            int(1e6 * min(net.round_timeout_s, net.lease_ms / 1000.0)),
    }
    if is_rendezvous:
        ours["listen/endpoints"] = [net.rendezvous]   # --listen is for the other roles on this host
        ours["connect/endpoints"] = list(net.connect)
    else:
        listen = list(net.listen) or [f"{net.rendezvous.split('/')[0]}/127.0.0.1:0"]   # same protocol (tcp, tls)
        if agent is not None and net.agent_port_base:
            listen = [_with_port(e, net.agent_port_base + agent) for e in listen]
        ours["listen/endpoints"] = listen
        ours["connect/endpoints"] = [net.rendezvous, *net.connect]
    if net.zenoh_config:
        conf = load_config_file(net.zenoh_config.replace("{name}", name))
        default = zenoh.Config()
        for key, value in ours.items():
            if conf.get_json(key) == default.get_json(key):
                conf.insert_json5(key, json.dumps(value))
            else:
                log.info("zenoh config file sets %s; keeping it", key)
        return conf
    conf = zenoh.Config()
    for key, value in ours.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(net: NetConfig, *, name: str, is_rendezvous: bool = False, agent: int | None = None) -> zenoh.Session:
    if os.environ.get("RUST_LOG"):   # Zenoh's own log, to stdout (the secure launcher counts refusals in it)
        zenoh.try_init_log_from_env()
    return zenoh.open(zenoh_config(net, is_rendezvous=is_rendezvous, name=name, agent=agent))


BLOCK = zenoh.CongestionControl.BLOCK
DROP = zenoh.CongestionControl.DROP


def exit_process(status: int) -> None:
    """End a process main quickly once its sessions are closed and its files written: run the atexit handlers,
    flush, shut logging down, and ``os._exit``. Interpreter finalization of torch and Zenoh costs ~0.5 s of CPU
    per process, which at N = 10 on two cores delays the swarm's exit by seconds."""
    import atexit
    import logging
    import os
    import sys
    atexit._run_exitfuncs()   # what the process registered to run at exit (e.g. bench/probe.py's dump) still runs
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(status)
