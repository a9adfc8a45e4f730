"""The launcher's contract: bad flags fail fast with one line, without supervision a dying child stops the swarm
with a non-zero status (with it, see test_supervise.py), Ctrl-C stops every child, and no process outlives the
run."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from swarm_helpers import FAST, LAUNCHER, ROOT, finish, launcher_log, rows, swarm, wait_for_file, wait_gone

pytestmark = pytest.mark.timeout(300)


@pytest.mark.parametrize("flags, message", [
    (["--agents", "0"], "n_agents"),
    (["--graph", "ring"], "invalid choice"),
    (["--lr-q", "fast"], "invalid float value"),
    (["--round-timeout-s", "9"], "below the lease"),
    (["--batch-size", "1000", "--buffer-size", "10"], "batch_size"),
])
def test_bad_flags_are_one_line_errors(tmp_path, flags, message):
    proc = subprocess.run([sys.executable, str(LAUNCHER), "--out", str(tmp_path / "run"), *flags], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


def _start_and_wait(tmp_path, *flags, episodes=400):
    out = tmp_path / "run"
    ctx = swarm(out, "--agents", "3", "--episodes", str(episodes), *FAST, *flags)
    proc = ctx.__enter__()
    wait_for_file(out / "pids.json", 60, proc)
    deadline = time.monotonic() + 120
    while not ((out / "metrics.csv").exists() and len(rows(out / "metrics.csv")) >= 2):
        assert proc.poll() is None and time.monotonic() < deadline, launcher_log(out)
        time.sleep(0.05)
    # read once every process is up: the launcher rewrites pids.json as it starts each one
    pids = json.loads((out / "pids.json").read_text())
    assert sorted(pids) == ["agent_0", "agent_1", "agent_2", "env_server", "topology"], pids
    return out, ctx, proc, pids


def test_without_supervision_a_killed_agent_fails_the_run_and_stops_the_rest(tmp_path):
    out, ctx, proc, pids = _start_and_wait(tmp_path, "--no-supervise")
    try:
        os.kill(pids["agent_1"], signal.SIGKILL)
        rc = finish(proc)
        assert rc == 1
        assert "agent_1 exited with status -9 (SIGKILL); stopping the swarm" in launcher_log(out)
        assert wait_gone(pids.values()) == []
        assert len(rows(out / "metrics.csv")) < 400
    finally:
        ctx.__exit__(None, None, None)


def test_ctrl_c_stops_every_process(tmp_path):
    out, ctx, proc, pids = _start_and_wait(tmp_path)
    try:
        proc.send_signal(signal.SIGINT)
        assert finish(proc) == 130
        assert wait_gone(pids.values()) == []
        assert "interrupted" in launcher_log(out)
        assert (out / "curves.png").exists()  # what ran is still plotted
    finally:
        ctx.__exit__(None, None, None)


def test_an_env_server_that_fails_still_writes_its_counters(tmp_path):
    # no agent host: the env server gives up after its start timeout (exit 2) and still writes env_server.json
    out = tmp_path / "run"
    with swarm(out, "--role", "env,topology", "--agents", "3", "--episodes", "5", "--start-timeout-s", "3",
               "--no-supervise", *FAST) as proc:
        assert finish(proc) == 1, launcher_log(out)
    assert "env_server exited with status 2; stopping the swarm" in launcher_log(out)
    report = json.loads((out / "env_server.json").read_text())
    assert report["status"] == "failed" and report["episodes"] == 0
    assert set(report["rejects"]) == {f"rejected_{r}" for r in ("too_large", "decode", "schema_version", "msg_type",
                                                                  "run_id", "sender", "field", "dtype", "shape",
                                                                  "non_finite", "stale", "future", "range",
                                                                  "duplicate", "not_neighbour", "norm", "far",
                                                                  "timeout")}
