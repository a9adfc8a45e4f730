"""The one place of the project's source that starts processes (tests/unit/test_unit_spawn_rule.py holds every
other module to that): the launcher's children, the grid runner's runs and evaluations, the benchmark's
workers and profilers, the monitor child, the openssl calls of the secure mode, and the process pools of
the in-process studies.

Every child keeps what its caller chose: where its output goes (a log file, a pipe, or nothing), its
environment and working folder, and, for the grid runner, its own session so that Ctrl-C reaches the
runner only. Stopping is SIGTERM (or the signal given), a grace period, then SIGKILL.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import IO

PIPE, STDOUT, DEVNULL = subprocess.PIPE, subprocess.STDOUT, subprocess.DEVNULL
Popen, CompletedProcess = subprocess.Popen, subprocess.CompletedProcess
TimeoutExpired, SubprocessError = subprocess.TimeoutExpired, subprocess.SubprocessError


def module_command(module: str, *args: str) -> list[str]:
    """``python -m module args...`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


def start(cmd: Sequence[str], *, log: IO | Path | None = None, stdout=None, env: dict | None = None,
          cwd: str | Path | None = None, own_session: bool = False, ignore_sigint: bool = False) -> subprocess.Popen:
    """Start ``cmd`` without waiting. ``log``: an open file, or a path appended to, that takes its stdout and
    stderr; otherwise ``stdout`` (PIPE to read it, DEVNULL to drop it, with stderr following it when PIPE).
    ``own_session``: a new session and process group (signals from the terminal do not reach it), with
    SIGINT at its default even where the caller was started with it ignored. ``ignore_sigint``: a terminal's
    Ctrl-C (SIGINT to the whole foreground process group) does not reach it; the caller stops it in order."""
    extra = {"start_new_session": True, "preexec_fn": _default_sigint} if own_session else {}
    if ignore_sigint:
        extra["preexec_fn"] = _ignore_sigint
    cwd = None if cwd is None else str(cwd)
    if isinstance(log, (str, Path)):
        with open(log, "a") as fh:
            return subprocess.Popen(list(cmd), stdout=fh, stderr=STDOUT, env=env, cwd=cwd, **extra)
    if log is not None:
        return subprocess.Popen(list(cmd), stdout=log, stderr=STDOUT, env=env, cwd=cwd, **extra)
    stderr = STDOUT if stdout is PIPE else stdout
    return subprocess.Popen(list(cmd), stdout=stdout, stderr=stderr, env=env, cwd=cwd, **extra)


def run(cmd: Sequence[str], *, timeout: float | None = None, env: dict | None = None,
        cwd: str | Path | None = None) -> subprocess.CompletedProcess:
    """Run ``cmd`` to its end and capture its output as text (raises TimeoutExpired past ``timeout``)."""
    return subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=None if cwd is None else str(cwd))


def call(cmd: Sequence[str], *, cwd: str | Path | None = None) -> int:
    """Run ``cmd`` to its end with this process's terminal as its output; its exit status."""
    return subprocess.call(list(cmd), cwd=None if cwd is None else str(cwd))


def stop(proc: subprocess.Popen, grace_s: float, sig: int = signal.SIGTERM) -> int:
    """Send ``sig`` (if it still runs), wait up to ``grace_s``, then SIGKILL; its exit status."""
    if proc.poll() is None:
        proc.send_signal(sig)
    return reap(proc, grace_s)


def reap(proc: subprocess.Popen, timeout_s: float) -> int:
    """Wait up to ``timeout_s`` for the process to end, then SIGKILL it; its exit status."""
    try:
        return proc.wait(timeout=max(0.1, timeout_s))
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def stop_all(procs: Iterable[subprocess.Popen], grace_s: float) -> None:
    """SIGCONT (a paused child cannot act on SIGTERM) and SIGTERM to every running one, then one shared grace
    period, then SIGKILL to what is left."""
    import time
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        reap(p, deadline - time.monotonic())


def kill_session(proc: subprocess.Popen) -> int:
    """SIGKILL to the whole session/process group a child started with ``own_session`` leads; then reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return proc.wait()


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` worker processes (the in-process studies run their variants and seeds in one)."""
    return ProcessPoolExecutor(workers)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
