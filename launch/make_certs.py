"""Generate a CA, one certificate per process, and one Zenoh config file per process for a secure run.

    python launch/make_certs.py --out certs --agents 3 --host 127.0.0.1

writes into ``certs/``:

* ``ca.pem`` (the CA certificate every process trusts) and ``ca.key`` (the CA's private key: keep it off the
  machines of the run; it is only needed to issue more certificates),
* ``<name>.pem`` / ``<name>.key`` for every process name (``env_server``, ``topology``, ``agent_0`` ..
  ``agent_<N-1>``): the certificate's common name (CN) is the process name, its subjectAltName lists every
  ``--host`` (the address the process is reached at, as written in the ``tls/<host>:<port>`` endpoints),
* ``<name>.json5``: that process's Zenoh config: TLS with mutual authentication (every process presents its
  certificate both when it listens and when it connects, since peers do both) and a deny-by-default access
  control list (ACL) that says what this process accepts from every other one.

Then start the run with TLS endpoints and the per-process file (``{name}`` is replaced by each process's name)::

    python launch/run_swarm.py --agents 3 --rendezvous tls/127.0.0.1:7447 --listen tls/127.0.0.1:0 \
        --zenoh-config 'certs/{name}.json5' ...

``--listen tls/...`` is needed: without it the other processes listen on plain tcp, and links made to those
ports carry no certificate, so every ACL drops what comes over them. A CA already in ``--out`` (``ca.pem`` +
``ca.key``) is reused, so more certificates can be issued for the same run.

Who enforces what: Zenoh applies an ACL only in the process that has it configured, so every process filters
what it RECEIVES (the ``ingress`` flow) by the sender's certificate CN: data (put), queries, replies,
declarations (subscribers, queryables, liveliness tokens). Declarations matter: a peer only sends a put or a
query to peers whose subscriber or queryable declaration it accepted. What a process sends (``egress``) is
allowed to every known process name. The rules, with ``<run>`` any run id (or ``--run-id``):

* env_server accepts from agent_i: put ``agent/i/action``; queries on ``env/ready`` and ``env/spec``;
  subscriptions to ``env/step``, ``env/control``, ``agent/i/reward``; the liveliness token ``alive/agent/i``.
  From topology: a subscription to ``env/control`` and the token ``alive/topology``.
* topology accepts from agent_i: queries on ``topology/round/*/agent/i`` (its own neighbours only); from
  env_server: put ``env/control``.
* agent_i accepts from env_server: put ``env/step``, ``env/control``, ``agent/i/reward``, replies on
  ``env/ready``/``env/spec``, its queryables and its subscriber of ``agent/*/action``, the token ``alive/env``;
  from topology: replies on ``topology/round/*/agent/i``, its queryable, the token ``alive/topology``; from
  agent_j: queries on ``agent/i/params``, put ``agent/i/verdict``, replies on ``agent/j/params``, j's queryable
  ``agent/j/params``, j's subscriber ``agent/j/verdict``, the token ``alive/agent/j``.
* everyone accepts liveliness subscriptions and liveliness queries on ``alive/**`` from every known process.

Anything else, and anything from a process whose certificate is not signed by the CA (no TLS link is set up at
all) or whose CN is not a process name of the run, is dropped before it reaches the application.

``--auth usrpwd`` writes user/password configs instead (no certificates, plain ``tcp/`` endpoints): Zenoh's
user/password check only identifies the connecting side to the listening one, so a peer mesh cannot apply a
per-user ACL both ways; the env server becomes a Zenoh router (``mode: "router"``) that holds ``passwords.txt``
(``user:password`` lines, mode 0600) and the whole ACL by user name, and every other process is its client
(``mode: "client"``, its own user and password, listening on nothing). Start that run with
``--rendezvous tcp/<host>:<port>`` and no ``--listen``. Traffic is not encrypted (see docs/security.md).

Needs the ``openssl`` command line tool.
"""
from __future__ import annotations

import argparse
import ipaddress
import json
import os
import secrets
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from a source checkout
    sys.path.insert(0, str(ROOT))

from swarm_proto import keys  # noqa: E402

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]


def process_names(n_agents: int) -> list[str]:
    return ["env_server", "topology", *(f"agent_{i}" for i in range(n_agents))]


# --- certificates ---------------------------------------------------------------------------------------------
def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise SystemExit("make_certs: the openssl command is not installed (e.g. apt-get install openssl)")
    proc = subprocess.run([exe, *args], cwd=str(cwd), capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"make_certs: openssl {' '.join(args[:2])} failed:\n{proc.stderr.strip()}")


def _san(hosts: list[str]) -> str:
    parts = []
    for host in hosts:
        try:
            ipaddress.ip_address(host)
            parts.append(f"IP:{host}")
        except ValueError:
            parts.append(f"DNS:{host}")
    return ",".join(parts)


def make_ca(out: Path, days: int, cn: str = "dpdac-swarm-ca") -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days), "-subj", f"/CN={cn}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=out)
    os.chmod(out / "ca.key", 0o600)


def make_leaf(out: Path, name: str, hosts: list[str], days: int, ca: str = "ca") -> None:
    """``<name>.key`` and ``<name>.pem``, CN = name, signed by ``<ca>.pem``/``<ca>.key`` in ``out``."""
    ext = out / f"{name}.ext"
    ext.write_text(f"subjectAltName={_san(hosts)}\nbasicConstraints=critical,CA:FALSE\n"
                   "keyUsage=critical,digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    try:
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=out)
        os.chmod(out / f"{name}.key", 0o600)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
                 "-CAcreateserial", "-out", f"{name}.pem", "-days", str(days), "-sha256", "-extfile", ext.name,
                 cwd=out)
    finally:
        ext.unlink(missing_ok=True)
        (out / f"{name}.csr").unlink(missing_ok=True)


def make_self_signed(out: Path, name: str, hosts: list[str], days: int = 2) -> None:
    """A certificate signed by nobody the run trusts (for tests of what an outsider can do)."""
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", f"{name}.key", "-out", f"{name}.pem", "-days", str(days), "-subj", f"/CN={name}",
             "-addext", f"subjectAltName={_san(hosts)}", "-addext", "extendedKeyUsage=serverAuth,clientAuth",
             cwd=out)
    os.chmod(out / f"{name}.key", 0o600)


# --- access control ---------------------------------------------------------------------------------------------
def _all(run: str) -> str:
    return f"{keys.PREFIX}/{run}/**"


def ingress_rules(me: str, sender: str, n_agents: int, run: str = "*") -> dict[str, list[str]]:
    """What process ``me`` accepts from process ``sender``: message kind -> key expressions (matched by
    inclusion). Built from ``swarm_proto.keys`` with ``*`` for the run id (or ``run``) and for indices."""
    agents = [f"agent_{i}" for i in range(n_agents)]
    allow: dict[str, list[str]] = {}

    def add(kind: str, *key_exprs: str) -> None:
        allow.setdefault(kind, []).extend(key_exprs)

    if me == "env_server":
        if sender in agents:
            i = int(sender.split("_")[1])
            add("put", keys.env_action(run, i), keys.env_ready(run, i))
            add("query", keys.env_spec(run))
            add("declare_subscriber", keys.agent_inbox(run, i))
            add("liveliness_token", keys.alive(run, "agent", i))
        elif sender == "topology":
            add("declare_subscriber", keys.topology_control(run))
            add("liveliness_token", keys.alive(run, "topology"))
    elif me == "topology":
        if sender in agents:
            add("query", keys.topology_round(run, "*", int(sender.split("_")[1])))
        elif sender == "env_server":
            add("put", keys.topology_control(run))
            add("liveliness_token", keys.alive(run, "env"))
    elif me in agents:
        i = int(me.split("_")[1])
        if sender == "env_server":
            add("put", keys.agent_step(run, i), keys.agent_control(run, i), keys.agent_control(run, "*"))
            add("reply", keys.env_spec(run))
            add("declare_queryable", keys.env_spec(run))
            add("declare_subscriber", keys.env_inbox(run))
            add("liveliness_token", keys.alive(run, "env"))
        elif sender == "topology":
            add("reply", keys.topology_round(run, "*", i))
            add("declare_queryable", keys.topology_all(run))
            add("liveliness_token", keys.alive(run, "topology"))
        elif sender in agents and sender != me:
            j = int(sender.split("_")[1])
            # the sender is the key's last index, so agent j may only push, and vouch, as itself
            add("put", keys.agent_params(run, i, j), keys.agent_verdict(run, i, j))
            add("declare_subscriber", keys.agent_inbox(run, j))
            add("liveliness_token", keys.alive(run, "agent", j))
    else:
        raise ValueError(f"unknown process name {me!r}")
    return allow


def _common_rules(run: str) -> list[dict]:
    """Egress of anything of the run to its processes; liveliness subscriptions and queries from them."""
    return [{"id": "egress", "permission": "allow", "flows": ["egress"], "messages": ALL_MESSAGES,
             "key_exprs": [_all(run)]},
            {"id": "liveliness", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": [keys.alive(run, "**")]}]


def access_control(me: str, n_agents: int, run: str = "*") -> dict:
    """The ``access_control`` section of peer ``me`` (TLS mode): deny by default; ingress by the sender's
    certificate CN; egress to every process of the run."""
    names = process_names(n_agents)
    everyone = [n for n in names if n != me]
    rules = _common_rules(run)
    subjects = [{"id": "run", "cert_common_names": everyone}]
    policies = [{"id": "run", "rules": ["egress", "liveliness"], "subjects": ["run"]}]
    for sender in everyone:
        _add_sender(rules, subjects, policies, sender, ingress_rules(me, sender, n_agents, run), "cert_common_names")
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_access_control(n_agents: int, run: str = "*") -> dict:
    """The ``access_control`` section of the env server as a Zenoh router (user/password mode): every message
    between clients passes through it, so it accepts from each sender (by user name) the union of what any
    process of the run accepts from that sender."""
    names = process_names(n_agents)
    rules = _common_rules(run)
    subjects = [{"id": "run", "usernames": [n for n in names if n != "env_server"]}]
    policies = [{"id": "run", "rules": ["egress", "liveliness"], "subjects": ["run"]}]
    for sender in names:
        if sender == "env_server":
            continue    # the router's own session is local: the ACL does not filter it
        allow: dict[str, list[str]] = {}
        for receiver in names:
            if receiver != sender:
                for kind, key_exprs in ingress_rules(receiver, sender, n_agents, run).items():
                    known = allow.setdefault(kind, [])
                    known.extend(k for k in key_exprs if k not in known)
        _add_sender(rules, subjects, policies, sender, allow, "usernames")
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _add_sender(rules: list, subjects: list, policies: list, sender: str, allow: dict[str, list[str]],
                field: str) -> None:
    if not allow:
        return
    subjects.append({"id": sender, field: [sender]})
    ids = []
    for kind, key_exprs in allow.items():
        rid = f"{sender}:{kind}"
        rules.append({"id": rid, "permission": "allow", "flows": ["ingress"], "messages": [kind],
                      "key_exprs": key_exprs})
        ids.append(rid)
    policies.append({"id": f"from {sender}", "rules": ids, "subjects": [sender]})


def tls_section(out: Path, name: str) -> dict:
    key, cert = str((out / f"{name}.key").resolve()), str((out / f"{name}.pem").resolve())
    return {"root_ca_certificate": str((out / "ca.pem").resolve()),
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "enable_mtls": True, "verify_name_on_connect": True}


def process_config(out: Path, name: str, n_agents: int, run: str = "*", auth: str = "cert",
                   password: str = "") -> dict:
    if auth == "cert":
        return {"transport": {"link": {"tls": tls_section(out, name)}},
                "access_control": access_control(name, n_agents, run)}
    if name == "env_server":    # the router: checks every client's password, enforces the whole ACL
        usrpwd = {"dictionary_file": str((out / "passwords.txt").resolve())}
        return {"mode": "router", "transport": {"auth": {"usrpwd": usrpwd}},
                "access_control": router_access_control(n_agents, run)}
    # a client: talks only to the router and listens on nothing; waits for the router at start (Zenoh's client
    # default is to give up at once)
    return {"mode": "client", "listen": {"endpoints": []}, "connect": {"timeout_ms": -1, "exit_on_failure": False},
            "transport": {"auth": {"usrpwd": {"user": name, "password": password}}}}


def write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make_certs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for the CA, certificates and configs")
    parser.add_argument("--agents", type=int, required=True, help="number of agents N (agent_0 .. agent_{N-1})")
    parser.add_argument("--host", action="append", default=[],
                        help="address the processes are reached at, as in the tls/<host>:<port> endpoints "
                             "(repeatable; every certificate names all of them; default 127.0.0.1)")
    parser.add_argument("--run-id", default="*", help="restrict the ACL to one run id (default: any run)")
    parser.add_argument("--days", type=int, default=30, help="certificate validity")
    parser.add_argument("--auth", choices=("cert", "usrpwd"), default="cert",
                        help="cert: TLS + mTLS, ACL by certificate CN (default); usrpwd: user/password "
                             "authentication, ACL by user name, no TLS")
    args = parser.parse_args(argv)
    if args.agents < 1:
        parser.error("--agents must be >= 1")
    if args.run_id != "*":
        try:
            keys.check_run_id(args.run_id)
        except ValueError as err:
            parser.error(str(err))
    hosts = args.host or ["127.0.0.1"]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    names = process_names(args.agents)
    passwords = {}
    if args.auth == "cert":
        if not (out / "ca.pem").exists():
            make_ca(out, args.days)
        for name in names:
            make_leaf(out, name, hosts, args.days)
    else:
        passwords = {name: secrets.token_urlsafe(18) for name in names if name != "env_server"}
        write_private(out / "passwords.txt", "".join(f"{n}:{p}\n" for n, p in passwords.items()))
    for name in names:
        conf = process_config(out, name, args.agents, args.run_id, args.auth, passwords.get(name, ""))
        write_private(out / f"{name}.json5", json.dumps(conf, indent=2) + "\n")
    endpoints = (f"--rendezvous tls/{hosts[0]}:7447 --listen tls/{hosts[0]}:0" if args.auth == "cert"
                 else f"--rendezvous tcp/{hosts[0]}:7447")
    print(f"wrote {'a CA, certificates and ' if args.auth == 'cert' else 'passwords.txt and '}{len(names)} "
          f"process configs to {out}\nstart a run with:\n  python launch/run_swarm.py --agents {args.agents} "
          f"{endpoints} --zenoh-config '{out}/{{name}}.json5'")
    return 0


if __name__ == "__main__":
    sys.exit(main())
