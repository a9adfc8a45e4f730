"""Per-step timestamps of the real env server and agent processes, without touching their code.

``install(folder)`` (called from ``bench/_probe/sitecustomize.py`` in every child process of a benchmarked
run) puts an import hook in place that wraps, once their modules are loaded:

* ``swarm_proto.messages.encode/decode``: the (episode, t) of every Step / Action encoded or decoded;
* ``swarm_proto.session.Inbox.push``: the arrival time of every ``step`` and ``action`` sample, taken in
  the Zenoh callback thread, i.e. when the message reached the process;
* ``swarm_proto.session.open_session``: the session, so that ``put`` of steps, actions and rewards is timed;
* ``AgentNode.act`` (actor inference), ``EnvServer.gather`` and the env's ``step``.

With ``DPDAC_BENCH_LEVERS`` (comma list) it also applies, in the same way, the fixes the benchmark measures
before anyone makes them in the system's code (two earlier levers, direct Zenoh callbacks and a numpy
actor for acting, were measured here and are now part of the system):

* ``local_topology``: ``AgentNode.neighbours`` computes G_k and the Metropolis weights locally from the pure
  ``swarm_consensus.graph`` functions (what a prefetch of the topology answer during the episode would achieve).

Times are ``time.monotonic()`` (CLOCK_MONOTONIC, the same clock in every process of the machine), so the
stamps of different processes can be subtracted. Each instrumented process writes
``<folder>/<role>_<pid>.json`` at exit. The wrappers add a few microseconds per message.
"""
from __future__ import annotations

import atexit
import importlib.abc
import importlib.machinery
import json
import os
import sys
import time

now = time.monotonic
REC: dict[str, list] = {k: [] for k in ("arr_step", "arr_action", "dec_step", "dec_action", "enc_step",
                                        "enc_action", "put_step", "put_action", "put_reward", "act", "gather",
                                        "envstep")}
STATE = {"role": None, "folder": None, "levers": set(), "config": None}


def _patch_messages(mod) -> None:
    enc, dec = mod.encode, mod.decode

    def encode(msg, run_id, src):
        name = type(msg).__name__
        if name == "Step":
            REC["enc_step"].append((msg.episode, msg.t, now()))
        elif name == "Action":
            REC["enc_action"].append((msg.episode, msg.t, now()))
        return enc(msg, run_id, src)

    def decode(payload, cls, run_id, sender):
        out = dec(payload, cls, run_id, sender)
        name = cls.__name__
        if name == "Step":
            REC["dec_step"].append((out.episode, out.t, now()))
        elif name == "Action":
            REC["dec_action"].append((out.episode, out.t, sender, now()))
        return out
    mod.encode, mod.decode = encode, decode


class _Session:
    """A Zenoh session whose ``put`` of steps, actions and rewards is timed; everything else passes through."""

    def __init__(self, session):
        self._s = session

    def put(self, key, payload, **kw):
        t0 = now()
        out = self._s.put(key, payload, **kw)
        t1 = now()
        k = str(key)
        if k.endswith("/env/step"):
            REC["put_step"].append((t0, t1, len(payload)))
        elif k.endswith("/action"):
            REC["put_action"].append((t0, t1, len(payload)))
        elif k.endswith("/reward"):
            REC["put_reward"].append((t0, t1, len(payload)))
        return out

    def __getattr__(self, name):
        return getattr(self._s, name)


def _patch_session(mod) -> None:
    orig_open = mod.open_session

    def open_session(*args, **kw):
        return _Session(orig_open(*args, **kw))
    mod.open_session = open_session
    orig_push = mod.Inbox.push

    def push(self, tag):
        cb = orig_push(self, tag)
        lst = REC.get(f"arr_{tag}")
        if lst is None:
            return cb

        def timed(item, cb=cb, lst=lst):
            lst.append(now())
            cb(item)
        return timed
    mod.Inbox.push = push


def _patch_node(mod) -> None:
    cls = mod.AgentNode
    act, run_forever = cls.act, cls.run_forever

    def timed_act(self, obs):
        t0 = now()
        out = act(self, obs)
        REC["act"].append((t0, now()))
        return out

    def timed_run(self):
        STATE["role"] = "central" if self.agent < 0 else f"agent_{self.agent}"
        return run_forever(self)
    cls.act, cls.run_forever = timed_act, timed_run
    if "local_topology" in STATE["levers"]:
        _lever_local_topology(mod)


def _lever_local_topology(mod) -> None:
    from swarm_proto.config import RunConfig, read_section
    from swarm_proto.messages import Neighbours
    from swarm_consensus.graph import metropolis_weights, neighbours_of, sample_graph
    from topology.config import TopologyConfig

    def neighbours(self, round_k):
        cfg = STATE.get("topology_cfg")
        if cfg is None:
            path = STATE["config"] or sys.argv[sys.argv.index("--config") + 1]
            cfg = STATE["topology_cfg"] = (read_section(path, "run", RunConfig), read_section(path, "topology",
                                                                                             TopologyConfig))
        run, topo = cfg
        adj = sample_graph(run.n_agents, round_k, run.seed, topo.graph, topo.density, topo.link_failure_rate)
        nbrs, weights, self_w = neighbours_of(adj, metropolis_weights(adj), self.agent)
        return Neighbours(round=round_k, agent=self.agent, neighbours=nbrs, weights=weights, self_weight=self_w)
    mod.AgentNode.neighbours = neighbours


def _patch_server(mod) -> None:
    cls = mod.EnvServer
    init, gather, serve = cls.__init__, cls.gather, cls.serve

    def timed_init(self, *args, **kw):
        init(self, *args, **kw)
        step = self.env.step

        def timed_step(actions):
            t0 = now()
            out = step(actions)
            REC["envstep"].append((t0, now()))
            return out
        self.env.step = timed_step

    def timed_gather(self, episode, t):
        t0 = now()
        out = gather(self, episode, t)
        REC["gather"].append((episode, t, t0, now()))
        return out

    def timed_serve(self):
        STATE["role"] = "env_server"
        return serve(self)
    cls.__init__, cls.gather, cls.serve = timed_init, timed_gather, timed_serve


HOOKS = {"swarm_proto.messages": _patch_messages, "swarm_proto.session": _patch_session,
         "agent_node.node": _patch_node, "env_server.server": _patch_server}


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        hook = HOOKS.get(name)
        if hook is None:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_patch(module, exec_module=exec_module, hook=hook):
            exec_module(module)
            hook(module)
        spec.loader.exec_module = exec_and_patch
        return spec


def _dump() -> None:
    if STATE["role"] is None or STATE["folder"] is None:
        return
    path = os.path.join(STATE["folder"], f"{STATE['role']}_{os.getpid()}.json")
    try:
        with open(path + ".tmp", "w") as fh:
            json.dump({"role": STATE["role"], "pid": os.getpid(), **REC}, fh)
        os.replace(path + ".tmp", path)
    except OSError:
        pass


def install(folder: str | None, levers: str | None = None, config: str | None = None) -> None:
    """Record per-step stamps into ``folder`` (None: record nothing) and apply ``levers`` (comma list)."""
    if any(isinstance(f, _Finder) for f in sys.meta_path):
        return
    lever_set = set(filter(None, (levers if levers is not None else os.environ.get("DPDAC_BENCH_LEVERS", "")).split(",")))
    unknown = lever_set - {"local_topology"}
    if unknown:
        raise ValueError(f"unknown levers {sorted(unknown)}")
    STATE.update(folder=folder, levers=lever_set, config=config)
    if folder:
        os.makedirs(folder, exist_ok=True)
        atexit.register(_dump)
    if any(m in sys.modules for m in HOOKS):
        raise RuntimeError(f"install before importing {sorted(m for m in HOOKS if m in sys.modules)}")
    sys.meta_path.insert(0, _Finder())
