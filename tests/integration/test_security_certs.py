"""Certificates of the secure mode (issue 5, check 7; issue 20): what ``launch/make_certs.py`` writes (a CA, one
certificate and key per process, configs zenoh loads from any folder), and what a certificate that cannot work does.

A certificate that cannot work (a name that is not the address, another run's, another CA's) stops the launcher
within seconds with one line that names the file or the endpoint and the reason; a certificate of another run
from the run's own CA gets a link, and the ACL refuses and counts everything on it.
"""
from __future__ import annotations

import json
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from security.certs import N_AGENTS, RID, run_make_certs
from security.intruders import Intruder, peer_config, tls_client, wait_until
from swarm_helpers import FAST, LAUNCHER, ROOT, finish, launcher_log, swarm, wait_for_file
from launch.make_certs import common_name, make_leaf, process_names
from launch.run_swarm import free_port
from swarm_proto import keys
from swarm_transport.session import load_config_file

pytestmark = pytest.mark.timeout(300)


@pytest.fixture
def certs(tmp_path) -> Path:
    return run_make_certs(tmp_path / "certs", "--host", "127.0.0.1", "--run-id", RID)


def _openssl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["openssl", *args], input="", capture_output=True, text=True, timeout=30)


def test_make_certs_writes_a_ca_certificates_and_loadable_configs(certs, tmp_path):
    assert stat.S_IMODE(certs.stat().st_mode) == 0o700
    for name in process_names(N_AGENTS):
        cert, key = certs / f"{name}.pem", certs / f"{name}.key"
        assert _openssl("verify", "-CAfile", str(certs / "ca.pem"), str(cert)).returncode == 0, name
        text = _openssl("x509", "-in", str(cert), "-noout", "-subject", "-ext", "subjectAltName").stdout
        assert f"CN = {name}@{RID}" in text and "IP Address:127.0.0.1" in text, text
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
        # the file names its certificates relative to itself (no path of the machine that made it) ...
        raw = json.loads((certs / f"{name}.json5").read_text())
        assert raw["transport"]["link"]["tls"]["listen_certificate"] == f"{name}.pem"
        # ... and they resolve against the file's folder, wherever it was copied to
        moved = tmp_path / "elsewhere" / "certs"
        if not moved.exists():
            moved.parent.mkdir()
            subprocess.run(["cp", "-a", str(certs), str(moved)], check=True)
        conf = load_config_file(str(moved / f"{name}.json5"))   # raises on any key zenoh does not know
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
        assert tls["listen_certificate"] == tls["connect_certificate"] == str(moved / f"{name}.pem")
        acl = json.loads(conf.get_json("access_control"))
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        # the ACL knows this run's identities and this run's keys only
        assert {cn for sub in acl["subjects"] for cn in sub["cert_common_names"]} == {
            common_name(n, RID) for n in process_names(N_AGENTS) if n != name}
        assert all(k.startswith(f"dpdac/{RID}/") for rule in acl["rules"] for k in rule["key_exprs"])
    assert stat.S_IMODE((certs / "ca.key").stat().st_mode) == 0o600
    # an existing CA is never reused silently; --ca names it
    again = subprocess.run([sys.executable, str(ROOT / "launch" / "make_certs.py"), "--out", str(certs),
                            "--agents", "1", "--run-id", "other"], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already holds a CA" in again.stderr and "Traceback" not in again.stderr
    issued = run_make_certs(tmp_path / "issued", "--run-id", "other", "--ca", str(certs))
    assert (issued / "ca.pem").read_text() == (certs / "ca.pem").read_text() and not (issued / "ca.key").exists()
    assert _openssl("verify", "-CAfile", str(certs / "ca.pem"), str(issued / "agent_0.pem")).returncode == 0


def _launcher(*args: str) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    proc = subprocess.run([sys.executable, str(LAUNCHER), "--quiet", *args], cwd=str(ROOT), capture_output=True,
                          text=True, timeout=120)
    return proc, time.monotonic() - started


def test_a_certificate_that_cannot_work_stops_the_launcher_in_one_line_within_seconds(tmp_path, certs):
    run = ["--agents", str(N_AGENTS), "--episodes", "5", *FAST, "--start-timeout-s", "60"]
    # (a) a subjectAltName that is not the address of the endpoints: found before anything starts
    wrong_name = run_make_certs(tmp_path / "wrong_name", "--host", "10.9.9.9", "--run-id", RID)
    proc, took = _launcher(*run, "--out", str(tmp_path / "r1"), "--run-id", RID, "--secure", "--certs", str(wrong_name))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"{wrong_name / 'env_server.pem'}: does not name 127.0.0.1" in lines[-1], lines
    assert took < 30, took
    # (b) certificates made for another run id: not this run's identities
    proc, took = _launcher(*run, "--out", str(tmp_path / "r2"), "--run-id", "another", "--certs", str(certs))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"CN '{common_name('env_server', RID)}' is not '{common_name('env_server', 'another')}'" in proc.stderr
    assert took < 30, took

    # (c) another CA, which only the handshake shows: the env server and the topology with one CA, the agents with
    # another, as two hosts would be if their folders came from two make_certs calls
    other_ca = run_make_certs(tmp_path / "other_ca", "--host", "127.0.0.1", "--run-id", RID)
    port = free_port()
    shared = [*run, "--run-id", RID, "--rendezvous", f"tcp/127.0.0.1:{port}", "--secure"]
    host_a, host_b = tmp_path / "a", tmp_path / "b"
    with swarm(host_a, *shared, "--role", "env,topology", "--certs", str(certs)) as env_host:
        wait_for_file(host_a / "config.json", 60, env_host)
        started = time.monotonic()
        with swarm(host_b, *shared, "--role", "agents", "--certs", str(other_ca)) as agents_host:
            rc = finish(agents_host)
        took = time.monotonic() - started
        assert env_host.poll() is None    # the env host waits on: it cannot know whether more agents will come
        # (d) the same CA, another run's identity (a CA named for several runs, --ca): TLS accepts the link, since
        # the CA signed it, and the env server's ACL, which names this run's CNs only, refuses all of it
        earlier = tmp_path / "earlier_same_ca"
        earlier.mkdir()
        make_leaf(earlier, "agent_1", ["127.0.0.1"], days=2, cn=common_name("agent_1", "earlier"), ca_dir=certs)
        intruder = Intruder("same_ca_other_run", peer_config(
            [f"tls/127.0.0.1:{port}"], tls_client(certs / "ca.pem", earlier / "agent_1.key", earlier / "agent_1.pem")))
        try:
            wait_until(lambda: intruder.peers() >= 1, 30, "the same-CA intruder's link")
            intruder.token(keys.alive(RID, "agent", 1))
            intruder.subscribe(keys.agent_step(RID, 1))
            assert not intruder.matching(keys.env_ready(RID, 1), timeout_s=2.0)   # no declaration reached it
            wait_until(lambda: (host_a / "refused.json").exists() and json.loads(
                (host_a / "refused.json").read_text())["env_server"]["acl_denied"] >= 2, 30,
                "the env server to count the same-CA intruder's refused declarations")
            assert intruder.counts()["samples"] == {}
        finally:
            intruder.close()
    text = launcher_log(host_b)
    failed = [line for line in text.splitlines() if line.startswith("run failed: ")]
    print(f"\nagents host stopped after {took:.1f} s: {failed}")
    assert rc == 1 and "Traceback" not in text, text
    assert len(failed) == 1 and f"TLS to tls/127.0.0.1:{port} failed: invalid peer certificate" in failed[0], text
    assert took < 50, took      # the start timeout is 60 s; most of this is the processes starting (imports)
    # and the env server counted the handshakes it refused (written when its launcher was stopped)
    refused = json.loads((host_a / "refused.json").read_text())
    print(f"env host refused: {refused}")
    assert refused["env_server"]["tls_handshake"] >= 1, refused
