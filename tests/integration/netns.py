"""Hosts made of Linux network namespaces, for multi-host tests on one machine; and the launcher run inside them.

``Network`` builds one "switch" namespace holding a bridge, and one namespace per host with a veth link to it
(host side ``eth0``, address ``10.213.0.<k>``). Every name carries a random suffix, so parallel runs never
collide; addresses and ports may repeat across runs because each run's namespaces are separate networks. The
switch namespace's empty firewall is what the bridge sees, whatever the machine's own iptables say.

A partition takes a host's switch port down (its ``eth0`` keeps its address and routes, as behind a cut
cable); loss is an ``iptables`` rule on the host's INPUT (the kernel here has no netem). ``close`` kills any
process still in the namespaces and deletes them, so it belongs in a ``finally`` or a fixture teardown.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from swarm_helpers import LAUNCHER, ROOT

SUBNET = "10.213.0"
# Zenoh 1.10 closes a dead TCP link with SO_LINGER (10 s, compiled in): close() blocks the rx worker thread that
# runs it until the unsent data is delivered or 10 s pass, and with the default 2 rx threads every other link of
# that process stalls meanwhile, so one host cut off froze the whole swarm for 8-46 s here. More rx threads keep
# the other hosts going; every process reads this variable when its Zenoh runtime starts.
ZENOH_RUNTIME = "(rx: (worker_threads: 4))"


class NamespacesUnavailable(RuntimeError):
    """This machine cannot create network namespaces at all (not root, no ``ip``, no kernel support)."""


def ip(*args: str) -> str:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.stdout.strip()}")
    return proc.stdout


@dataclass
class Host:
    label: str
    ns: str        # namespace name
    addr: str      # its eth0 address
    port: str      # its veth end on the switch

    def endpoint(self, port: int) -> str:
        return f"tcp/{self.addr}:{port}"

    def argv(self, *cmd: str) -> list[str]:
        """``cmd`` run inside this host (``ip netns exec`` execs it: the pid stays the command's own)."""
        return ["ip", "netns", "exec", self.ns, *cmd]


class Network:
    def __init__(self, labels: list[str]):
        self.tag = uuid.uuid4().hex[:6]
        self.switch = f"dpsw-{self.tag}"
        self.hosts = {label: Host(label, f"dp{label}-{self.tag}", f"{SUBNET}.{k + 1}", f"v{label}{self.tag}")
                      for k, label in enumerate(labels)}
        self.made: list[str] = []

    def __getitem__(self, label: str) -> Host:
        return self.hosts[label]

    def _add_ns(self, name: str) -> None:
        ip("netns", "add", name)
        self.made.append(name)
        ip("-n", name, "link", "set", "lo", "up")

    def create(self) -> "Network":
        if shutil.which("ip") is None:
            raise NamespacesUnavailable("the `ip` command (iproute2) is not installed")
        try:
            self._add_ns(self.switch)
        except RuntimeError as err:
            raise NamespacesUnavailable(f"cannot create a network namespace: {err}") from None
        try:
            ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            ip("-n", self.switch, "link", "set", "br0", "up")
            for host in self.hosts.values():
                self._add_ns(host.ns)
                ip("link", "add", host.port, "netns", self.switch, "type", "veth", "peer", "name", "eth0",
                   "netns", host.ns)
                ip("-n", self.switch, "link", "set", host.port, "master", "br0", "up")
                ip("-n", host.ns, "addr", "add", f"{host.addr}/24", "dev", "eth0")
                ip("-n", host.ns, "link", "set", "eth0", "up")
            self.wait_reachable(timeout_s=20.0)
        except BaseException:
            self.close()
            raise
        return self

    def wait_reachable(self, timeout_s: float) -> None:
        """Every host reaches every other: a TCP connect to a closed port is refused (not timed out) once the
        bridge forwards."""
        probe = ("import socket, sys\ns = socket.socket(); s.settimeout(1.0)\n"
                 "try:\n    s.connect((sys.argv[1], 9))\nexcept ConnectionRefusedError:\n    pass\n")
        deadline = time.monotonic() + timeout_s
        pairs = [(a, b) for a in self.hosts.values() for b in self.hosts.values() if a is not b]
        while pairs:
            a, b = pairs[0]
            done = subprocess.run(a.argv(sys.executable, "-c", probe, b.addr), capture_output=True, timeout=30)
            if done.returncode == 0:
                pairs.pop(0)
            elif time.monotonic() > deadline:
                raise RuntimeError(f"host {a.label} cannot reach {b.label} ({b.addr}) within {timeout_s} s: "
                                   f"{done.stderr.decode(errors='replace')[-300:]}")

    # --- failures -----------------------------------------------------------------------------------------
    def partition(self, label: str) -> None:
        ip("-n", self.switch, "link", "set", self.hosts[label].port, "down")

    def heal(self, label: str) -> None:
        ip("-n", self.switch, "link", "set", self.hosts[label].port, "up")

    def drop_input(self, label: str, probability: float) -> None:
        """Random loss of everything ``label`` receives (a DROP on the sender's OUTPUT would fail sendto)."""
        if shutil.which("iptables") is None:
            raise RuntimeError("iptables is not installed: apt-get install -y iptables")
        rule = ["iptables", "-A", "INPUT", "-m", "statistic", "--mode", "random", "--probability", str(probability),
                "-j", "DROP"]
        proc = subprocess.run(self.hosts[label].argv(*rule), capture_output=True, text=True, timeout=30)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(rule)} in {label}: {proc.stderr.strip()}")

    def input_drops(self, label: str) -> int:
        """Packets the loss rule dropped so far."""
        text = subprocess.run(self.hosts[label].argv("iptables", "-L", "INPUT", "-v", "-n", "-x"),
                              capture_output=True, text=True, timeout=30).stdout
        return sum(int(line.split()[0]) for line in text.splitlines() if "DROP" in line and "statistic" in line)

    # --- teardown ---------------------------------------------------------------------------------------
    def close(self) -> None:
        """Kill what still runs in our namespaces (a process keeps its namespace alive), then delete them."""
        for name in reversed(self.made):
            pids = subprocess.run(["ip", "netns", "pids", name], capture_output=True, text=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
        for name in reversed(self.made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        self.made = []


# --- the launcher on a host ---------------------------------------------------------------------------------
@dataclass
class HostRun:
    """One ``run_swarm.py`` started inside a host, in its own process group."""

    host: Host
    out: Path
    proc: subprocess.Popen
    log_path: Path

    def log(self) -> str:
        text = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
        for child in sorted((self.out / "logs").glob("*.log")) if (self.out / "logs").exists() else []:
            tail = child.read_text(errors="replace").splitlines()[-15:]
            text += f"\n--- {child.name} (last lines)\n" + "\n".join(tail)
        return f"=== host {self.host.label}: {' '.join(self.proc.args[4:])}\n{text}"


def start_launcher(host: Host, out: Path, *args: str) -> HostRun:
    out.parent.mkdir(parents=True, exist_ok=True)
    log_path = out.parent / f"{out.name}.launcher.log"
    cmd = host.argv(sys.executable, str(LAUNCHER), "--out", str(out), "--quiet", *args)
    env = dict(os.environ)
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    with open(log_path, "w") as logf:
        proc = subprocess.Popen(cmd, cwd=str(ROOT), stdout=logf, stderr=subprocess.STDOUT, start_new_session=True,
                                env=env)
    return HostRun(host, out, proc, log_path)


def stop_launchers(runs: list[HostRun], grace_s: float = 15.0) -> None:
    """SIGTERM every launcher's process group (its children are in it), then SIGKILL what is left."""
    for r in runs:
        try:
            os.killpg(r.proc.pid, signal.SIGTERM if r.proc.poll() is None else signal.SIGKILL)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + grace_s
    for r in runs:
        try:
            r.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        try:  # children of a finished launcher must be gone too
            os.killpg(r.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        if r.proc.poll() is None:
            r.proc.wait(timeout=10)


@contextmanager
def launchers(specs: list[tuple[Host, Path, list[str]]]):
    """Start one launcher per (host, out, args); yields the HostRuns; every process group is gone on exit."""
    runs: list[HostRun] = []
    try:
        for host, out, args in specs:
            runs.append(start_launcher(host, out, *args))
        yield runs
    finally:
        stop_launchers(runs)
