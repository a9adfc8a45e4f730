"""Certificates for the security tests: ``launch/make_certs.py`` run as a user would, for a 3-agent run."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from swarm_helpers import ROOT

N_AGENTS = 3
RID = "certs01"     # the run id of the certificates make_certs writes here


def run_make_certs(out: Path, *extra: str) -> Path:
    proc = subprocess.run([sys.executable, str(ROOT / "launch" / "make_certs.py"), "--out", str(out),
                           "--agents", str(N_AGENTS), *extra], cwd=str(ROOT), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out

