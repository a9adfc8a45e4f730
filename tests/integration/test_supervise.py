"""Supervision (issue 20): an agent process that dies unplanned (SIGKILL from outside the launcher, as a crash or
the OOM killer would) is restarted from its last checkpoint while the others train on, and the run completes;
one that keeps dying fails the run with a one-line reason; the new flags' bad values are one-line errors."""
from __future__ import annotations

import json
import os
import re
import signal
import time

import pytest

from launch import run_swarm
from swarm_helpers import FAST, launcher_log, rows, swarm, wait_for_file, wait_gone, wait_rows

pytestmark = pytest.mark.timeout(300)
QUICK_TIMEOUTS = ["--lease-ms", "2000", "--round-timeout-s", "1.0", "--topology-timeout-s", "1.0",
                  "--verdict-grace-s", "0.3", "--barrier-timeout-s", "10"]
CHECKPOINTS = [f for f in FAST if f not in ("--checkpoint-every", "0")] + ["--checkpoint-every", "5"]


def _pids(out) -> dict:
    return json.loads((out / "pids.json").read_text())


def _wait_new_pid(out, name: str, old: int, proc, timeout_s: float = 60.0) -> int:
    """The pid of ``name``'s next process once the launcher restarted it (pids.json is rewritten at each start)."""
    deadline = time.monotonic() + timeout_s
    while True:
        pid = _pids(out).get(name)
        if pid is not None and pid != old:
            return pid
        assert proc.poll() is None, f"the launcher exited ({proc.returncode}) before restarting {name}"
        assert time.monotonic() < deadline, f"{name} was not restarted within {timeout_s} s"
        time.sleep(0.05)


def test_an_agent_killed_from_outside_is_restarted_from_its_checkpoint_and_the_run_completes(tmp_path):
    out = tmp_path / "run"
    episodes = 120   # a restarted agent needs seconds to start (Python, torch, Zenoh): room for it to play on
    with swarm(out, "--agents", "3", "--episodes", str(episodes), "--link-failure-rate", "0.3",
               "--restart-backoff-s", "0.5", *QUICK_TIMEOUTS, *CHECKPOINTS, timeout_s=240) as proc:
        wait_for_file(out / "pids.json", 60, proc)
        wait_rows(out / "metrics.csv", 12, proc)   # past the checkpoint of episode 10
        pids = _pids(out)
        killed_at = len(rows(out / "metrics.csv"))
        t_kill = time.monotonic()
        os.kill(pids["agent_1"], signal.SIGKILL)
        _wait_new_pid(out, "agent_1", pids["agent_1"], proc)
        assert time.monotonic() - t_kill >= 0.5   # the backoff
        rc = proc.wait(timeout=max(1.0, proc.deadline - time.monotonic()))
    text = launcher_log(out)
    assert rc == 0, text
    assert "agent_1 exited with status -9 (SIGKILL) unplanned; restart 1 of at most 3" in text
    assert "run failed" not in text
    # the run played every episode, the undisturbed agents all of them
    assert [int(r["episode"]) for r in rows(out / "metrics.csv")] == list(range(episodes))
    for i in (0, 2):
        assert [int(r["episode"]) for r in rows(out / f"agent_{i}.csv")] == list(range(episodes))
    # faults.csv: the crash, then the restart, both with the unplanned kind
    faults = [(f["kind"], f["target"], f["action"]) for f in rows(out / "faults.csv")]
    assert faults == [("crash_agent", "agent_1", "SIGKILL"), ("crash_agent", "agent_1", "restart")], faults
    crash, restart = rows(out / "faults.csv")
    assert float(restart["time_s"]) - float(crash["time_s"]) >= 0.5
    assert killed_at <= int(crash["episode"]) <= int(restart["episode"])
    # agent 1 resumed from its checkpoint (every 5 episodes) and played on from there to the end, with a gap
    log1 = (out / "logs" / "agent_1.log").read_text()
    m = re.search(r"resumed from .* \(episode (\d+),", log1)
    assert m, log1[-2000:]
    resumed = int(m.group(1))
    assert resumed % 5 == 0 and 10 <= resumed <= int(crash["episode"]), (resumed, crash)
    agent1 = rows(out / "agent_1.csv")
    episodes1 = [int(r["episode"]) for r in agent1]
    # the rows before the kill run up to the gap: the agent may have ended an episode or two past killed_at (the
    # env server's row count) before the signal landed
    gap = next((k for k in range(1, len(episodes1)) if episodes1[k] != episodes1[k - 1] + 1), len(episodes1))
    before, after = agent1[:gap], agent1[gap:]
    assert before and after and int(before[-1]["episode"]) >= killed_at - 1, episodes1
    assert int(after[0]["episode"]) >= max(resumed, int(restart["episode"])), (episodes1, resumed, restart)
    assert [int(r["episode"]) for r in after] == list(range(int(after[0]["episode"]), episodes))
    missed = sorted(set(range(episodes)) - set(episodes1))
    assert missed and killed_at - 5 <= missed[0] and missed[-1] < int(after[0]["episode"]), (missed, episodes1)
    at_checkpoint = next(r for r in agent1 if int(r["episode"]) == resumed - 1)
    assert int(after[0]["episodes"]) == int(at_checkpoint["episodes"]) + 1   # counters continue from it
    print(f"agent 1 killed at episode {crash['episode']}, restarted at {restart['episode']} from the checkpoint of "
          f"episode {resumed}, played again from episode {after[0]['episode']}; missed {missed}")


def test_an_agent_that_keeps_dying_fails_the_run_with_a_one_line_reason(tmp_path):
    out = tmp_path / "run"
    with swarm(out, "--agents", "3", "--episodes", "400", "--max-restarts", "1", "--restart-backoff-s", "0.2",
               *QUICK_TIMEOUTS, *FAST, timeout_s=180) as proc:
        wait_for_file(out / "pids.json", 60, proc)
        wait_rows(out / "metrics.csv", 3, proc)
        first = _pids(out)
        os.kill(first["agent_1"], signal.SIGKILL)
        second = _wait_new_pid(out, "agent_1", first["agent_1"], proc)
        os.kill(second, signal.SIGKILL)   # it dies again as soon as it is back
        t_kill = time.monotonic()
        rc = proc.wait(timeout=60)
        stopped_in = time.monotonic() - t_kill
    text = launcher_log(out)
    assert rc == 1, text
    assert stopped_in < 30, stopped_in   # noticed at once; the time is the other children's SIGTERM grace at most
    reason = "agent_1 exited with status -9 (SIGKILL) again after 1 restart (--max-restarts 1); stopping the swarm"
    assert text.rstrip().splitlines()[-1] == f"run failed: {reason}", text[-2000:]
    assert wait_gone([*first.values(), second]) == []
    faults = [(f["kind"], f["target"], f["action"]) for f in rows(out / "faults.csv")]
    assert faults == [("crash_agent", "agent_1", "SIGKILL"), ("crash_agent", "agent_1", "restart"),
                      ("crash_agent", "agent_1", "SIGKILL"), ("crash_agent", "agent_1", "give_up")], faults
    assert len(rows(out / "metrics.csv")) < 400


@pytest.mark.parametrize("flags, message", [
    (["--max-restarts", "-1"], "argument --max-restarts: must be a whole number >= 0, got '-1'"),
    (["--max-restarts", "three"], "argument --max-restarts: must be a whole number >= 0, got 'three'"),
    (["--max-restarts", "1.5"], "argument --max-restarts: must be a whole number >= 0, got '1.5'"),
    (["--restart-backoff-s", "-0.5"], "argument --restart-backoff-s: must be a number of seconds >= 0, got '-0.5'"),
    (["--restart-backoff-s", "soon"], "argument --restart-backoff-s: must be a number of seconds >= 0, got 'soon'"),
    (["--restart-backoff-max-s", "nan"], "argument --restart-backoff-max-s: must be a number of seconds >= 0"),
    (["--restart-backoff-max-s", "inf"], "argument --restart-backoff-max-s: must be a number of seconds >= 0"),
])
@pytest.mark.timeout(30)
def test_bad_supervision_flags_are_one_line_errors(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_:
        run_swarm.parse_args(["--out", str(tmp_path / "run"), *flags])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    last = err.rstrip().splitlines()[-1]   # argparse's usage, then the reason in one line
    assert last.startswith("run_swarm: error: ") and message in last, err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()


@pytest.mark.timeout(30)
def test_supervision_flags_and_backoff(tmp_path):
    args, _ = run_swarm.parse_args(["--out", str(tmp_path / "run")])
    assert (args.max_restarts, args.restart_backoff_s, args.restart_backoff_max_s) == (3, 1.0, 30.0)
    args, _ = run_swarm.parse_args(["--out", str(tmp_path / "run"), "--max-restarts", "5", "--no-supervise"])
    assert args.max_restarts == 0
    sup = run_swarm.Supervisor(None, None, max_restarts=10, backoff_s=0.5, backoff_max_s=3.0)
    assert [sup.delay(n) for n in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
