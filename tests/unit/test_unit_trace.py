"""The explicit trace hooks (swarm_transport/trace.py): off unless DPDAC_TRACE is set when the module is
imported, one file per traced process at exit, and bench/probe.py's critical path from such files."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.probe import PARTS, step_split

ROOT = Path(__file__).resolve().parents[2]


def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if k != "DPDAC_TRACE"}
    return subprocess.run([sys.executable, "-c", code], env={**clean, **env}, cwd=str(ROOT), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.timeout(90)
def test_off_by_default_and_one_file_per_process_when_on(tmp_path):
    code = ("from swarm_transport import trace\nprint(trace.ON)\ntrace.start('agent_1')\n"
            "if trace.ON:\n    trace.add('act', 2, 5, 0.5)\n")
    off = _python(code)
    assert off.returncode == 0 and off.stdout.strip() == "False"
    on = _python(code, DPDAC_TRACE=str(tmp_path / "t"))
    assert on.returncode == 0 and on.stdout.strip() == "True"
    files = list((tmp_path / "t").glob("agent_1_*.json"))
    assert len(files) == 1
    data = json.loads(files[0].read_text())
    assert data["role"] == "agent_1" and len(data["act"]) == 1 and data["act"][0][:3] == [2, 5, 0.5]
    assert data["put_step"] == []


def _write(folder: Path, role: str, **records) -> None:
    folder.mkdir(exist_ok=True)
    (folder / f"{role}_1.json").write_text(json.dumps({"role": role, "pid": 1, **records}))


@pytest.mark.timeout(30)
def test_step_split_follows_the_last_agent(tmp_path):
    # episode 1, step 0: obs published 10.0-10.1; agent 1's action is accepted last (10.9); next obs at 11.5
    _write(tmp_path, "env_server", put_step=[[1, 0, 64, 10.0, 10.1], [1, 1, 64, 11.3, 11.5]],
           gather=[[1, 0, 10.1, 11.0]], envstep=[[1, 0, 11.05, 11.2]],
           got_action=[[1, 0, 0, 10.5], [1, 0, 1, 10.9]])
    _write(tmp_path, "agent_0", got_step=[[1, 0, 10.2]], act=[[1, 0, 10.25, 10.3]], put_action=[[1, 0, 10.3, 10.4]])
    _write(tmp_path, "agent_1", got_step=[[1, 0, 10.3]], act=[[1, 0, 10.4, 10.6]], put_action=[[1, 0, 10.6, 10.8]])
    got = step_split(tmp_path, 2)
    assert got["available"] and got["steps"] == 1
    want = dict(zip(PARTS, (0.2, 0.1, 0.2, 0.2, 0.1, 0.1, 0.05, 0.15, 0.3)))
    assert got["critical_path_mean_s"] == pytest.approx(want)
    assert got["cycle_s_mean"] == pytest.approx(1.4) == pytest.approx(sum(want.values()))
    assert got["obs_spread_s"] == pytest.approx(0.1)
    assert step_split(tmp_path, 3) == {"available": False, "files": 3}
