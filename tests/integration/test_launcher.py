"""The launcher's contract: bad flags fail fast with one line, without supervision a dying child stops the swarm
with a non-zero status (with it, see test_supervise.py), Ctrl-C stops every child, a run stopped by Ctrl-C
resumes exactly where it stopped, and no process outlives the run."""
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


def test_a_run_stopped_by_ctrl_c_resumes_to_the_same_numbers_as_one_that_never_stopped(tmp_path):
    """Ctrl-C as a terminal sends it (SIGINT to the launcher's whole process group) in the middle of a run, then
    --resume: every episode's return, cost and λ, and every agent's buffer, are what the uninterrupted run has, to
    the last bit. The env server ends the episode under way first, and the agents checkpoint at its end."""
    flags = ["--agents", "3", "--episodes", "24", "--seed", "5", *FAST]
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    with swarm(whole, *flags) as proc:
        assert finish(proc) == 0, launcher_log(whole)
    with swarm(cut, *flags) as proc:
        deadline = time.monotonic() + 120
        while (not (cut / "metrics.csv").exists() or len(rows(cut / "metrics.csv")) < 10) \
                and time.monotonic() < deadline:
            assert proc.poll() is None, launcher_log(cut)
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        assert finish(proc) == 130, launcher_log(cut)
    stopped = len(rows(cut / "metrics.csv"))
    assert 10 <= stopped < 24
    logs = "".join((cut / "logs" / f"{name}.log").read_text() for name in ("env_server", "agent_0", "agent_1"))
    assert f"stopped after episode {stopped - 1}, as asked" in logs and "Traceback" not in logs
    assert (cut / "checkpoints" / "agent_2.replay").is_dir()     # the stop checkpoint of an unfinished run
    with swarm(cut, "--resume", str(cut)) as proc:
        assert finish(proc) == 0, launcher_log(cut)
    columns = ("episode", "team_return", "team_cost", "lambda_mean", "alpha_mean", "steps", "missing_actions")
    assert [[r[c] for c in columns] for r in rows(cut / "metrics.csv")] == \
           [[r[c] for c in columns] for r in rows(whole / "metrics.csv")]
    for i in range(3):
        mine, theirs = rows(cut / f"agent_{i}.csv"), rows(whole / f"agent_{i}.csv")
        assert [(r["episode"], r["lambda"], r["buffer"], r["loss_actor"]) for r in mine] == \
               [(r["episode"], r["lambda"], r["buffer"], r["loss_actor"]) for r in theirs], i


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
