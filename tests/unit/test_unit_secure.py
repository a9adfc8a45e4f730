"""The launcher's secure mode without the network: when it is on, what it does to the endpoints and paths, which
flag combinations are one-line errors, and how the children's Zenoh log lines are counted (launch/secure.py)."""
from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import pytest

from launch import secure
from launch.make_certs import write_run_certs
from launch.run_swarm import parse_args


def _parse(tmp_path, *flags):
    return parse_args(["--out", str(tmp_path / "run"), "--agents", "3", *flags])


def test_loopback_runs_stay_plain_and_keep_their_endpoints(tmp_path):
    _, sections = _parse(tmp_path, "--rendezvous", "tcp/127.0.0.1:7447")
    assert sections["security"].mode == "plain"
    assert sections["net"].rendezvous == "tcp/127.0.0.1:7447" and sections["net"].zenoh_config == ""


def test_a_non_loopback_endpoint_makes_the_run_secure_with_absolute_paths(tmp_path):
    _, sections = _parse(tmp_path, "--rendezvous", "tcp/10.0.0.1:7447", "--listen", "tcp/10.0.0.1:0")
    net, sec = sections["net"], sections["security"]
    assert sec.mode == "tls" and sec.certs_dir == str((tmp_path / "run" / "certs").resolve())
    assert net.rendezvous == "tls/10.0.0.1:7447" and net.listen == ("tls/10.0.0.1:0",)
    assert net.zenoh_config == str(Path(sec.certs_dir) / "{name}.json5")
    assert secure.certificate_hosts(net) == ["10.0.0.1", "127.0.0.1"]


def test_insecure_opts_out_with_a_one_line_warning(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="run_swarm"):
        _, sections = _parse(tmp_path, "--rendezvous", "tcp/10.0.0.1:7447", "--insecure")
    assert sections["security"].mode == "plain" and sections["net"].rendezvous == "tcp/10.0.0.1:7447"
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1 and "tcp/10.0.0.1:7447 is not loopback" in warnings[0], warnings


def test_a_relative_zenoh_config_is_made_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "certs").mkdir()
    for name in ("env_server", "topology", "agent_0", "agent_1", "agent_2"):
        (tmp_path / "certs" / f"{name}.json5").write_text("{}")
    _, sections = _parse(tmp_path, "--zenoh-config", "certs/{name}.json5")
    assert sections["net"].zenoh_config == str(tmp_path / "certs" / "{name}.json5")


@pytest.mark.parametrize("flags, message", [
    (["--secure", "--insecure"], "--insecure contradicts"),
    (["--secure", "--zenoh-config", "x/{name}.json5"], "drop --zenoh-config"),
    (["--secure", "--role", "agents", "--agent-ids", "0"], "one CA for all of them"),
    (["--certs", "/nonexistent/certs"], "ca.pem is missing"),
    (["--secure", "--ca", "/nonexistent/ca"], "it needs ca.pem and ca.key"),
    (["--secure", "--algo", "masac-lag"], "decentralized runs only"),
    (["--zenoh-config", "/nonexistent/{name}.json5"], "/nonexistent/env_server.json5 (for env_server) does not exist"),
])
def test_contradictions_and_missing_files_are_one_line_errors(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_:
        _parse(tmp_path, *flags)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert message in err.strip().splitlines()[-1], err


def test_every_run_gets_a_fresh_ca(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    write_run_certs(a, "r1", 1, ["127.0.0.1"], days=1)
    write_run_certs(b, "r1", 1, ["127.0.0.1"], days=1)
    assert (a / "ca.pem").read_text() != (b / "ca.pem").read_text()
    with pytest.raises(ValueError, match="already holds a CA"):
        write_run_certs(a, "r2", 1, ["127.0.0.1"], days=1)


# lines as Zenoh 1.10.2 writes them (ANSI colours and all), measured on these machines
_DROP = ("\x1b[2m2026-12-17T02:11:42.8Z\x1b[0m \x1b[34mTRACE\x1b[0m  rx-0 ThreadId(09) "
         "\x1b[2mzenoh::net::routing::interceptor\x1b[0m\x1b[2m:\x1b[0m Msg intercepted!\n")
_ALERT = ("2026-12-17T02:11:25.684142Z  WARN acc-0 ThreadId(05) zenoh_link_tls::unicast: received fatal alert: "
          "DecryptError. Hint: increase the system open file limit.\n")
_BAD_NAME = ("2026-12-17T02:12:01.1Z DEBUG net-0 ThreadId(03) zenoh::net::runtime::orchestrator: Unable to connect to "
             "configured peer tls/127.0.0.1:17447! Can not create a new TLS link bound to IpAddress(V4(Ipv4Addr(["
             "127, 0, 0, 1]))): invalid peer certificate: certificate not valid for name \"127.0.0.1\"; certificate is only "
             "valid for IpAddress(10.9.9.9) at /root/.cargo/git/zenoh-link-tls/src/unicast.rs:378.. Retry in 250ms.\n")
_NOT_UP = ("2026-12-17T02:12:01.1Z DEBUG net-0 ThreadId(03) zenoh::net::runtime::orchestrator: Unable to connect to "
           "configured peer tls/127.0.0.1:17447! Can not create a new TLS link bound to 127.0.0.1:17447: Connection "
           "refused (os error 111) at /root/.cargo/git/zenoh-link-tls/src/unicast.rs:300.. Retry in 250ms.\n")


def test_log_watch_counts_refusals_and_names_the_endpoint_of_a_certificate_failure(tmp_path):
    watch = secure.LogWatch(tmp_path)
    log_path = tmp_path / "agent_0.log"
    lines = ["agent 0: a line of its own\n", _DROP, _DROP, _ALERT, _NOT_UP, _BAD_NAME, _DROP]
    watch.attach("agent_0", io.BytesIO("".join(lines).encode()), log_path)
    watch.close()
    assert watch.snapshot() == {"agent_0": {"acl_denied": 3, "tls_handshake": 2}}
    assert watch.fatal == ('agent_0: TLS to tls/127.0.0.1:17447 failed: invalid peer certificate: certificate not '
                           'valid for name "127.0.0.1"; certificate is only valid for IpAddress(10.9.9.9)')
    text = log_path.read_text()
    # the process's own lines and the TLS failures stay in its log, without colours; dropped messages and retries
    # of a rendezvous not up yet do not flood it
    assert "a line of its own" in text and "DecryptError" in text and "\x1b" not in text
    assert "Msg intercepted" not in text and "Connection refused" not in text
    counts = watch.write(["agent_0", "agent_1"], final=True)
    assert counts["agent_1"] == {"acl_denied": 0, "tls_handshake": 0}
    assert json.loads((tmp_path / "refused.json").read_text()) == counts
    assert secure.summary(counts) == "refused: agent_0 acl_denied 3, agent_0 tls_handshake 2"
