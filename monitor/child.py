"""The monitor as a child of the launcher (``run_swarm.py --monitor PORT``): started beside the run's processes,
stopped with them, never supervised (the run does not depend on it; if it dies the launcher says so and goes on)."""
from __future__ import annotations

import argparse
import logging
import socket
from pathlib import Path

from launch import spawn

log = logging.getLogger("run_swarm")
HTTP_HOST = "127.0.0.1"


def http_port(text: str) -> int:
    """An argparse type: a TCP port in [0, 65535] (0: any free one)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a port number in [0, 65535], got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number in [0, 65535], got {text!r}")
    return port


def claim_port(port: int, host: str = HTTP_HOST) -> int:
    """The port to serve on (0: a free one), checked free now so a port in use is a one-line error before the run
    starts; ValueError otherwise."""
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError as err:
            raise ValueError(f"--monitor {port}: cannot serve on {host}:{port}: {err.strerror or err}") from None
        return s.getsockname()[1]


class MonitorChild:
    def __init__(self, out: Path, run_id: str, net, port: int, env: dict, cwd: str):
        """``net``: the run's NetConfig (where to connect, the lease, a Zenoh config file)."""
        self.url = f"http://{HTTP_HOST}:{port}/"
        cmd = spawn.module_command("monitor", "--run-id", run_id, "--http-host", HTTP_HOST, "--http-port", str(port),
               "--faults", str(out / "faults.csv"), "--lease-ms", str(net.lease_ms))
        for endpoint in (net.rendezvous, *net.connect):
            cmd += ["--connect", endpoint]
        for endpoint in net.listen:
            cmd += ["--listen", endpoint]
        if net.zenoh_config:
            cmd += ["--zenoh-config", net.zenoh_config]
        self.log_path = out / "logs" / "monitor.log"
        self.proc = spawn.start(cmd, log=self.log_path, env=env, cwd=cwd, ignore_sigint=True)   # stopped by stop()
        self._told = False

    def check(self) -> None:
        """Say once if the monitor ended early (the run goes on without it)."""
        if self._told or self.proc.poll() is None:
            return
        self._told = True
        lines = self.log_path.read_text(errors="replace").splitlines()
        log.warning("the monitor exited with status %s; the run goes on without it: %s", self.proc.returncode,
                    lines[-1] if lines else "")

    def stop(self, grace_s: float = 5.0) -> None:
        spawn.stop(self.proc, grace_s)
