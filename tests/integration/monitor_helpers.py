"""Reading a live monitor from tests: its JSON endpoints, its event stream, and waits on what it serves."""
from __future__ import annotations

import http.client
import json
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

from swarm_helpers import ROOT, rows


def get_json(base: str, path: str, timeout_s: float = 5.0):
    with urllib.request.urlopen(base + path, timeout=timeout_s) as resp:
        return json.loads(resp.read())


def wait_state(base: str, done, proc: subprocess.Popen | None, timeout_s: float, what: str) -> dict:
    """Poll /api/state until ``done(state)``; the state. Fails if the launcher (``proc``) ends first."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            state = get_json(base, "/api/state")
            if done(state):
                return state
        except OSError:
            pass   # the monitor is not serving yet
        assert proc is None or proc.poll() is None, f"the launcher ended before {what}"
        assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
        time.sleep(0.02)


def env_points(state: dict) -> int:
    return len(state["series"].get("env", {}).get("episode", []))


def read_events(base: str, count: int, timeout_s: float = 10.0) -> list[tuple[str, dict]]:
    """The first ``count`` server-sent events of /events, as (event, data)."""
    host, port = base.split("//")[1].split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=timeout_s)
    conn.request("GET", "/events")
    resp = conn.getresponse()
    assert resp.status == 200 and resp.getheader("Content-Type").startswith("text/event-stream")
    events, event, data = [], None, []
    try:
        while len(events) < count:
            line = resp.fp.readline().decode().rstrip("\n")
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                data.append(line[6:])
            elif line == "" and event is not None:
                events.append((event, json.loads("".join(data))))
                event, data = None, []
    finally:
        conn.close()
    return events


def child_pid(parent: int, module: str) -> int:
    """The pid of ``parent``'s child running ``python -m <module>``."""
    children = Path(f"/proc/{parent}/task/{parent}/children").read_text().split()
    for pid in map(int, children):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"-m" in argv and argv[argv.index(b"-m") + 1] == module.encode():
            return pid
    raise AssertionError(f"{parent} has no child running -m {module}")


def by_episode(path: Path) -> dict[int, dict]:
    """A CSV's rows by episode; the first row of each (a row being written at the end may be cut short)."""
    out: dict[int, dict] = {}
    for row in rows(path):
        try:
            out.setdefault(int(row["episode"]), row)
        except (TypeError, ValueError):
            pass
    return out


def assert_rows_equal(served: list[dict], csv_rows: dict[int, dict], lists=()) -> None:
    """Every served row equals the CSV row of its episode in every CSV column: numbers exactly, the link columns
    as the same text, empty cells absent."""
    for got in served:
        want = csv_rows[got["episode"]]
        for col, text in want.items():
            if col in lists:
                assert got[col] == text, (got["episode"], col, got[col], text)
            elif text == "":
                assert col not in got, (got["episode"], col)
            else:
                assert got[col] == float(text), (got["episode"], col, got[col], text)


@contextmanager
def standalone_monitor(run_id: str, rendezvous: str, http_port: int, log_path: Path):
    """``python -m monitor`` as the multi-host role starts it: run id and an endpoint, no file of the run."""
    log = open(log_path, "w")
    proc = subprocess.Popen([sys.executable, "-m", "monitor", "--run-id", run_id, "--connect", rendezvous,
                             "--http-port", str(http_port)], cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()
