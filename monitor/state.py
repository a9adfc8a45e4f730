"""The monitor's picture of one run, built from what it hears (pure: no Zenoh, no sockets; times are passed in).

It is fed four kinds of input, from any thread (one lock guards everything):
- ``on_sample(key, payload)``: a ``Stats`` put on ``dpdac/<run>/monitor/...`` by the env server (its metrics.csv
  row), an agent (its agent_<i>.csv row and round-k links) or the topology service (its counters);
- ``on_alive(key, present)``: a liveliness token of ``dpdac/<run>/alive/...`` appearing or going;
- ``on_settings(settings)``: the run's shared settings, from the env server's spec reply;
- ``on_fault(row)``: a row of faults.csv, where the monitor runs beside the launcher.
Anything malformed is a counted rejection with a ``Reject`` reason (``rejects``), never an exception.

What it serves: ``snapshot()`` (everything, for a page that just opened), ``updates(cursor)`` (what is new since a
cursor, for the event stream) and ``rows(name)`` (the last rows of one process, as its CSV has them).
"""
from __future__ import annotations

import math
import re
import threading
from array import array
from collections import deque

from monitor.links import round_links
from swarm_proto import keys
from swarm_proto.config import cost_threshold
from swarm_proto.messages import ProtocolError, Reject, RejectCounter, Stats, decode

ENV_SERIES = ("team_return", "team_cost", "play_s", "train_s_mean", "round_s_mean", "episode_s", "disagreement",
              "missing_actions", "agents_ready", "lambda_mean", "alpha_mean")
AGENT_SERIES = ("lambda", "alpha", "return")
LIST_FIELDS = ("neighbours", "arrived", "received_from", "sent_to")
STAT_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
MAX_VALUES = 256          # figures in one Stats, at most
MAX_STAT = 1e12           # |value| of a figure, at most
MAX_AGENTS = 4096         # agent indices accepted while the run's N is not known yet
MAX_EPISODE = 10**9
MAX_FAULTS = 10000
KEEP_ROUNDS = 16


def _finite_or_none(values) -> list:
    return [v if math.isfinite(v) else None for v in values]


class MonitorState:
    def __init__(self, run_id: str, *, keep_rows: int = 512):
        self.rid = keys.check_run_id(run_id)
        self.keep_rows = keep_rows
        self.lock = threading.Lock()
        self.rejects = RejectCounter("monitor")
        self.settings: dict | None = None
        self.processes: dict[str, dict] = {}
        self.rows: dict[str, deque] = {}
        self.series: dict[str, dict[str, array]] = {}
        self.rounds: dict[int, dict[int, dict]] = {}
        self.faults: list[dict] = []
        self.missing_actions = 0
        self.version = 0
        self._graph_cache: tuple[int, dict | None] = (-1, None)
        self._alive_head = f"{keys.PREFIX}/{self.rid}/alive/"

    # --- what the run is ------------------------------------------------------------------------------------
    @property
    def n_agents(self) -> int | None:
        n = (self.settings or {}).get("run", {}).get("n_agents")
        return n if isinstance(n, int) and n > 0 else None

    @property
    def episodes(self) -> int | None:
        m = (self.settings or {}).get("run", {}).get("episodes")
        return m if isinstance(m, int) and m > 0 else None

    def on_settings(self, settings) -> None:
        """The shared settings of the run (the env server's config.json without its host's own settings)."""
        with self.lock:
            if not isinstance(settings, dict) or not isinstance(settings.get("run"), dict):
                self.rejects.add(ProtocolError(Reject.FIELD, "settings are not a map of config sections"))
                return
            self.settings = settings
            self.version += 1

    def run_info(self) -> dict:
        s = self.settings or {}
        run, learner = s.get("run", {}), s.get("learner", {})
        return {"run_id": self.rid, "n_agents": self.n_agents, "episodes": self.episodes, "task": run.get("task"),
                "algo": learner.get("algo"), "threshold": cost_threshold(s),
                "settings_known": self.settings is not None, "topology": s.get("topology")}

    # --- inputs ------------------------------------------------------------------------------------------------
    def on_sample(self, key: str, payload: bytes, now: float = 0.0) -> bool:
        """One put on a monitor key; False (and a counted rejection) if it is not a valid Stats."""
        with self.lock:
            self.version += 1   # (a rejection is news too: the page shows the monitor's own counts)
            try:
                self._on_stats(key, payload, now)
                return True
            except ProtocolError as err:
                self.rejects.add(err, key)
                return False
            except Exception as err:  # noqa: BLE001 - a monitor must never fall over on input
                self.rejects.add(ProtocolError(Reject.FIELD, f"{type(err).__name__}: {err}"), key)
                return False

    def _on_stats(self, key: str, payload: bytes, now: float) -> None:
        try:
            role, index = keys.parse_monitor_key(self.rid, key)
        except ValueError:
            raise ProtocolError(Reject.MSG_TYPE, "no message travels on this key") from None
        n = self.n_agents
        if index is not None and index >= (n or MAX_AGENTS):
            raise ProtocolError(Reject.SENDER, f"agent {index} >= N")
        src = index if role == "agent" else role
        msg = decode(payload, Stats, self.rid, src)
        self._check(msg, n)
        name = f"agent_{index}" if role == "agent" else ("env_server" if role == "env" else "topology")
        proc = self._process(name)
        if role != "topology" and proc["episode"] is not None and msg.episode <= proc["episode"]:
            raise ProtocolError(Reject.DUPLICATE if msg.episode == proc["episode"] else Reject.STALE,
                                f"stats of episode {msg.episode}, last {proc['episode']}")
        values = msg.values
        proc.update(host=msg.host, pid=msg.pid, episode=msg.episode, last_seen=now, cpu_s=values.get("cpu_s"),
                    rss_mb=values.get("rss_mb"))
        proc["rejects"] = {k[len("rejected_"):]: int(v) for k, v in values.items() if k.startswith("rejected_") and v}
        if role == "topology":
            proc["answered"] = values.get("answered")
            return
        row = {**values, "episode": msg.episode}
        for field in LIST_FIELDS:
            row[field] = ";".join(map(str, getattr(msg, field)))
        if role == "agent":
            row["missing"] = ";".join(str(j) for j in msg.neighbours if j not in msg.received_from)
            proc["missed"] = values.get("steps_missed")
            links = {"arrived": list(msg.arrived), "received_from": list(msg.received_from),
                     "neighbours": list(msg.neighbours), "self_weight": values.get("self_weight")}
            self.rounds.setdefault(msg.episode, {})[index] = links
            for old in sorted(self.rounds)[:-KEEP_ROUNDS]:
                del self.rounds[old]
            self._append(name, msg.episode, values, AGENT_SERIES)
        else:
            self.missing_actions += int(values.get("missing_actions", 0))
            proc["missed"] = self.missing_actions
            self._append("env", msg.episode, values, ENV_SERIES)
        self.rows.setdefault(name, deque(maxlen=self.keep_rows)).append(row)

    def _check(self, msg: Stats, n: int | None) -> None:
        limit = self.episodes if self.episodes is not None else MAX_EPISODE
        if not 0 <= msg.episode <= limit:
            raise ProtocolError(Reject.RANGE, f"stats of episode {msg.episode}; the run has {limit}")
        if len(msg.values) > MAX_VALUES:
            raise ProtocolError(Reject.RANGE, f"{len(msg.values)} figures > {MAX_VALUES}")
        for name, value in msg.values.items():
            if not STAT_NAME.fullmatch(name) or abs(value) > MAX_STAT:
                raise ProtocolError(Reject.RANGE, f"figure {name[:70]!r} = {value:.3g}")
        upper = n or MAX_AGENTS
        for field in LIST_FIELDS:
            got = getattr(msg, field)
            if len(got) > upper or not all(0 <= j < upper for j in got):
                raise ProtocolError(Reject.RANGE, f"{field} {got[:8]} outside [0, {upper})")
        if len(msg.host) > 255 or not 0 <= msg.pid < 2**31:
            raise ProtocolError(Reject.RANGE, f"host of {len(msg.host)} characters or pid {msg.pid}")

    def _process(self, name: str) -> dict:
        if name not in self.processes:
            role, _, index = name.partition("_")
            self.processes[name] = {
                "name": name, "role": {"env": "env server"}.get(role, role),
                "index": int(index) if role == "agent" else None, "alive": None, "host": None, "pid": None,
                "episode": None, "cpu_s": None, "rss_mb": None, "missed": None, "rejects": {}, "last_seen": None,
                "alive_since": None}
        return self.processes[name]

    def _append(self, series: str, episode: int, values: dict, fields: tuple) -> None:
        cols = self.series.setdefault(series, {f: array("d") for f in ("episode", *fields)})
        cols["episode"].append(float(episode))
        for f in fields:
            cols[f].append(values.get(f, math.nan))

    def on_alive(self, key: str, present: bool, now: float = 0.0) -> None:
        """A liveliness token appeared (``present``) or went away."""
        with self.lock:
            rest = key[len(self._alive_head):] if key.startswith(self._alive_head) else ""
            if rest in ("env", "topology"):
                name = "env_server" if rest == "env" else "topology"
            else:
                try:
                    index = keys.parse_alive_agent(self.rid, key)
                except ValueError:
                    self.rejects.add(ProtocolError(Reject.MSG_TYPE, "not a liveliness token of the run"), key)
                    return
                if index >= (self.n_agents or MAX_AGENTS):
                    self.rejects.add(ProtocolError(Reject.SENDER, f"liveliness of agent {index} >= N"), key)
                    return
                name = f"agent_{index}"
            proc = self._process(name)
            was = proc["alive"]
            proc["alive"], proc["alive_since"] = present, now
            if was is True and not present:
                self._add_fault({"episode": self._episode_now(), "kind": "left", "target": name,
                                 "action": "liveliness token gone", "source": "liveliness", "time_s": now})
            elif was is False and present:
                self._add_fault({"episode": self._episode_now(), "kind": "rejoined", "target": name,
                                 "action": "liveliness token back", "source": "liveliness", "time_s": now})
            self.version += 1

    def on_fault(self, row: dict) -> None:
        """One row of faults.csv (time_s, episode, kind, target, action)."""
        with self.lock:
            try:
                episode = int(row["episode"])
                time_s = float(row["time_s"])
                text = {k: str(row[k]) for k in ("kind", "target", "action")}
            except (KeyError, TypeError, ValueError):
                self.rejects.add(ProtocolError(Reject.FIELD, f"faults.csv row {str(row)[:80]}"), "faults.csv")
                return
            if not 0 <= episode <= MAX_EPISODE or not math.isfinite(time_s) or any(len(v) > 64 for v in text.values()):
                self.rejects.add(ProtocolError(Reject.RANGE, f"faults.csv row {str(row)[:80]}"), "faults.csv")
                return
            self._add_fault({"episode": episode, **text, "source": "faults.csv", "time_s": time_s})
            self.version += 1

    def _add_fault(self, fault: dict) -> None:
        if len(self.faults) < MAX_FAULTS:
            self.faults.append(fault)
        else:
            self.rejects.add(ProtocolError(Reject.TOO_LARGE, f"more than {MAX_FAULTS} faults"), "faults")

    def _episode_now(self) -> int:
        """The episode under way: the one after the env server's last row, else after any agent's."""
        env = self.processes.get("env_server", {}).get("episode")
        if env is not None:
            return env + 1
        done = [p["episode"] for p in self.processes.values() if p["episode"] is not None]
        return max(done) + 1 if done else 0

    # --- what it serves ----------------------------------------------------------------------------------------
    def graph(self) -> dict | None:
        """The latest round: the last one the env server logged that agents reported links for, else the latest
        any agent reported."""
        if self._graph_cache[0] == self.version:
            return self._graph_cache[1]
        out = None
        if self.rounds:
            env = self.processes.get("env_server", {}).get("episode")
            done = [k for k in self.rounds if env is None or k <= env]
            k = max(done) if done else max(self.rounds)
            n = self.n_agents or 1 + max([i for i in self.rounds[k]]
                                         + [j for r in self.rounds[k].values() for j in r["neighbours"]])
            out = round_links(n, k, self.rounds[k], self.settings)
        self._graph_cache = (self.version, out)
        return out

    def _processes(self) -> list[dict]:
        n = self.n_agents
        if n is not None:
            for i in range(n):
                self._process(f"agent_{i}")
            self._process("env_server")
            self._process("topology")
        order = {"env_server": (0, 0), "topology": (1, 0)}
        procs = sorted(self.processes.values(), key=lambda p: order.get(p["name"], (2, p["index"] or 0)))
        return [{**p, "rejected": sum(p["rejects"].values())} for p in procs]

    def _series_since(self, cursor: dict[str, int]) -> dict:
        return {name: {f: _finite_or_none(col[cursor.get(name, 0):]) for f, col in cols.items()}
                for name, cols in self.series.items()}

    def snapshot(self) -> dict:
        with self.lock:
            return self._view({})[0]

    def updates(self, cursor: dict | None) -> tuple[dict, dict]:
        """What is new since ``cursor`` (None: everything) and the cursor to pass next time."""
        with self.lock:
            return self._view(cursor or {})

    def _view(self, cursor: dict) -> tuple[dict, dict]:
        since = cursor.get("series", {})
        view = {"version": self.version, "run": self.run_info(), "processes": self._processes(),
                "graph": self.graph(), "series": self._series_since(since),
                "faults": self.faults[cursor.get("faults", 0):], "rejected": dict(self.rejects.counts)}
        return view, {"series": {name: len(cols["episode"]) for name, cols in self.series.items()},
                      "faults": len(self.faults)}

    def rows_of(self, name: str) -> list[dict]:
        with self.lock:
            return list(self.rows.get(name, ()))
