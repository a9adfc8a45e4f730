"""Generate a CA, one certificate per process, and one Zenoh config file per process for a secure run.

    python -m launch.make_certs --out ~/dpdac-certs/run01 --agents 3 --run-id run01 --host 127.0.0.1

writes into the folder (created mode 0700; keep it outside the checkout, or under an ignored ``certs/``):

* ``ca.pem`` (the CA certificate every process trusts) and ``ca.key`` (the CA's private key: keep it off the
  machines of the run; it is only needed to issue more certificates),
* ``<name>.pem`` / ``<name>.key`` for every process name (``env_server``, ``topology``, ``agent_0`` ..
  ``agent_<N-1>``): the certificate's common name (CN) is ``<name>@<run id>``, so a certificate is an identity in
  one run only, its subjectAltName lists every ``--host`` (the address the process is reached at, as written in
  the ``tls/<host>:<port>`` endpoints),
* ``<name>.json5``: that process's Zenoh config: TLS with mutual authentication (every process presents its
  certificate both when it listens and when it connects, since peers do both) and a deny-by-default access
  control list (ACL) that says what this process accepts from every other one, on this run's keys only. The
  file names its certificates relative to itself, so the folder works wherever it is copied to.

Then start the run with TLS endpoints and the per-process file (``{name}`` is replaced by each process's name)::

    python -m launch.run_swarm --agents 3 --run-id run01 --secure --certs ~/dpdac-certs/run01 ...

(``run_swarm --secure`` alone makes all of this itself, with a fresh CA, in ``<out>/certs/``; this tool is for
runs over several hosts, which must share one CA.) Without ``--run-id`` a fresh one is drawn and printed. A
folder that already holds a CA is refused; ``--ca DIR`` issues the certificates from the CA in DIR
(``ca.pem`` + ``ca.key``) instead of a new one.

Who enforces what: Zenoh applies an ACL only in the process that has it configured, so every process filters
what it RECEIVES (the ``ingress`` flow) by the sender's certificate CN: data (put), queries, replies,
declarations (subscribers, queryables, liveliness tokens). Declarations matter: a peer only sends a put or a
query to peers whose subscriber or queryable declaration it accepted. What a process sends (``egress``) is
allowed to every known process name. The rules, with ``<run>`` the run id:

* env_server accepts from agent_i: put ``env/action/i`` and ``env/ready/i``; queries on ``env/spec``; its
  subscription to its own inbox ``agent/i/**``; the liveliness token ``alive/agent/i``. From topology: a
  subscription to ``topology/control``, its queryable, and the token ``alive/topology``.
* topology accepts from agent_i: queries on ``topology/round/*/agent/i`` (its own neighbours only), i's
  subscription to its inbox, the token ``alive/agent/i``; from env_server: put ``topology/control``, its
  subscription to ``env/**`` and queryable ``env/spec``, the token ``alive/env``.
* agent_i accepts from env_server: put ``agent/i/step``, ``agent/i/control``, ``agent/*/control``; replies on
  and the queryable ``env/spec``; its subscription to ``env/**``; the token ``alive/env``. From topology:
  replies on ``topology/round/*/agent/i``, its queryable ``topology/round/*/agent/*``, its subscription to
  ``topology/control``, the token ``alive/topology``. From agent_j: put ``agent/i/params/j`` and
  ``agent/i/verdict/j`` (in j's own name only), j's subscription to its inbox ``agent/j/**``, the token
  ``alive/agent/j``.
* everyone accepts liveliness subscriptions and liveliness queries on ``alive/**`` from every known process.
* everyone accepts from every process of the run what it sends in its own name (``own_name_traffic``): a peer
  that joins a running swarm receives others' traffic until its declarations are known, and drops it unharmed.

Some accepted declarations route nothing (the receiver never sends on those keys); they are accepted so that an
honest run counts no refusal, and every refusal the launcher counts is someone's attempt.

Anything else, and anything from a process whose certificate is not signed by the CA (no TLS link is set up at
all) or whose CN is not a process name of this run, is dropped before it reaches the application.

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
import sys
from pathlib import Path

from launch import spawn
from swarm_proto import keys

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]


def process_names(n_agents: int) -> list[str]:
    """Every process of a run that can hold a certificate; the live monitor (``python -m monitor``) is one, though a
    run may have none."""
    return ["env_server", "topology", *(f"agent_{i}" for i in range(n_agents)), "monitor"]


# --- certificates ---------------------------------------------------------------------------------------------
def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise SystemExit("make_certs: the openssl command is not installed (e.g. apt-get install openssl)")
    proc = spawn.run([exe, *args], cwd=cwd)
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


def common_name(name: str, run_id: str) -> str:
    """The CN of process ``name``'s certificate in run ``run_id``: the ACLs of one run name only its own CNs, so a
    certificate issued for another run (even by the same CA) is nobody in this one."""
    return f"{name}@{run_id}"


def make_ca(out: Path, days: int, cn: str = "dpdac-swarm-ca") -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days), "-subj", f"/CN={cn}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=out)
    os.chmod(out / "ca.key", 0o600)


def make_leaf(out: Path, name: str, hosts: list[str], days: int, ca: str = "ca", cn: str | None = None,
              ca_dir: Path | None = None) -> None:
    """``<name>.key`` and ``<name>.pem`` in ``out``, CN = ``cn`` (default: name), signed by ``<ca>.pem`` /
    ``<ca>.key`` in ``ca_dir`` (default: out). A random serial: nothing is written next to the CA."""
    ca_dir = (ca_dir or out).resolve()
    ext = out / f"{name}.ext"
    ext.write_text(f"subjectAltName={_san(hosts)}\nbasicConstraints=critical,CA:FALSE\n"
                   "keyUsage=critical,digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    try:
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={cn or name}", cwd=out)
        os.chmod(out / f"{name}.key", 0o600)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", str(ca_dir / f"{ca}.pem"),
                 "-CAkey", str(ca_dir / f"{ca}.key"), "-set_serial", str(secrets.randbits(63)),
                 "-out", f"{name}.pem", "-days", str(days), "-sha256", "-extfile", ext.name, cwd=out)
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
def ingress_rules(me: str, sender: str, n_agents: int, run: str) -> dict[str, list[str]]:
    """What process ``me`` accepts from process ``sender`` in run ``run``: message kind -> key expressions
    (matched by inclusion). Built from ``swarm_proto.keys``, with ``*`` for indices where any is allowed."""
    agents = [f"agent_{i}" for i in range(n_agents)]
    allow: dict[str, list[str]] = {}

    def add(kind: str, *key_exprs: str) -> None:
        allow.setdefault(kind, []).extend(key_exprs)

    if sender == "monitor" and me != "monitor":
        # it only listens: its subscription to the statistics, and (the env server) its ask for the run's settings
        add("declare_subscriber", keys.monitor_all(run))
        if me == "env_server":
            add("query", keys.env_spec(run))
    elif me == "monitor":
        # each process's statistics on its own monitor key, its liveliness, and the env server's settings
        role = {"env_server": ("env", None), "topology": ("topology", None)}.get(
            sender, ("agent", int(sender.split("_")[1])) if sender in agents else None)
        if role is not None:
            add("put", keys.monitor(run, *role))
            add("liveliness_token", keys.alive(run, *role))
        if sender == "env_server":
            add("reply", keys.env_spec(run))
            add("declare_queryable", keys.env_spec(run))
            add("declare_subscriber", keys.env_inbox(run))              # route nothing here
        elif sender == "topology":
            add("declare_queryable", keys.topology_all(run))
            add("declare_subscriber", keys.topology_control(run))
        elif role is not None:
            add("declare_subscriber", keys.agent_inbox(run, role[1]))
    elif me == "env_server":
        if sender in agents:
            i = int(sender.split("_")[1])
            add("put", keys.env_action(run, i), keys.env_ready(run, i))
            add("query", keys.env_spec(run))
            add("declare_subscriber", keys.agent_inbox(run, i))
            add("liveliness_token", keys.alive(run, "agent", i))
        elif sender == "topology":
            add("declare_subscriber", keys.topology_control(run))
            # declarations that route nothing here (the env server never queries the topology), accepted so that a
            # run nobody attacks counts no refusal at all
            add("declare_queryable", keys.topology_all(run))
            add("liveliness_token", keys.alive(run, "topology"))
    elif me == "topology":
        if sender in agents:
            i = int(sender.split("_")[1])
            add("query", keys.topology_round(run, "*", i))
            add("declare_subscriber", keys.agent_inbox(run, i))     # the topology puts nothing: routes nothing
            add("liveliness_token", keys.alive(run, "agent", i))
        elif sender == "env_server":
            add("put", keys.topology_control(run))
            add("declare_subscriber", keys.env_inbox(run))          # likewise
            add("declare_queryable", keys.env_spec(run))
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
            add("declare_subscriber", keys.topology_control(run))   # an agent never puts there: routes nothing
            add("liveliness_token", keys.alive(run, "topology"))
        elif sender in agents and sender != me:
            j = int(sender.split("_")[1])
            # the sender is the key's last index, so agent j may only push, and vouch, as itself
            add("put", keys.agent_params(run, i, j), keys.agent_verdict(run, i, j))
            add("declare_subscriber", keys.agent_inbox(run, j))
            add("liveliness_token", keys.alive(run, "agent", j))
    else:
        raise ValueError(f"unknown process name {me!r}")
    if sender != me and sender in process_names(n_agents):
        for kind, key_exprs in own_name_traffic(sender, run).items():
            add(kind, *(k for k in key_exprs if k not in allow.get(kind, [])))
    return allow


def own_name_traffic(sender: str, run: str) -> dict[str, list[str]]:
    """What ``sender`` sends in its own name (its own index, or its role's keys), to whichever process: accepted
    by every process of the run. A peer that (re)joins a running swarm receives such puts and queries for others
    until its declarations have reached the senders (Zenoh sends to a new peer until it knows what the peer
    wants); they match no subscriber or queryable there and are dropped without harm. Accepting them keeps the
    refusal counts of an honest run at zero, so that each counted refusal is someone speaking in another's
    name or beyond its role."""
    # (the publisher of a process's statistics asks every peer whether it subscribes: a matching interest, which an
    # ACL takes for a subscription declared on that key)
    if sender == "env_server":
        return {"put": [keys.agent_step(run, "*"), keys.agent_control(run, "*"), keys.topology_control(run),
                        keys.monitor(run, "env")],
                "declare_subscriber": [keys.monitor(run, "env")]}
    if sender == "topology":
        return {"put": [keys.monitor(run, "topology")], "declare_subscriber": [keys.monitor(run, "topology")]}
    if sender.startswith("agent_"):
        j = int(sender.split("_")[1])
        return {"put": [keys.agent_params(run, "*", j), keys.agent_verdict(run, "*", j), keys.env_action(run, j),
                        keys.env_ready(run, j), keys.monitor(run, "agent", j)],
                "query": [keys.topology_round(run, "*", j), keys.env_spec(run)],
                "declare_subscriber": [keys.monitor(run, "agent", j)]}
    if sender == "monitor":
        return {"query": [keys.env_spec(run)]}
    return {}


def _common_rules(run: str) -> list[dict]:
    """Egress of anything of the run to its processes; liveliness subscriptions and queries from them."""
    return [{"id": "egress", "permission": "allow", "flows": ["egress"], "messages": ALL_MESSAGES,
             "key_exprs": [keys.run_all(run)]},
            {"id": "liveliness", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": [keys.alive(run, "**")]}]


def access_control(me: str, n_agents: int, run: str) -> dict:
    """The ``access_control`` section of peer ``me`` (TLS mode): deny by default; ingress by the sender's
    certificate CN (``common_name``: bound to the run id), on this run's keys only; egress to every process of
    the run."""
    names = process_names(n_agents)
    everyone = [n for n in names if n != me]
    rules = _common_rules(run)
    subjects = [{"id": "run", "cert_common_names": [common_name(n, run) for n in everyone]}]
    policies = [{"id": "run", "rules": ["egress", "liveliness"], "subjects": ["run"]}]
    for sender in everyone:
        _add_sender(rules, subjects, policies, sender, ingress_rules(me, sender, n_agents, run), "cert_common_names",
                    common_name(sender, run))
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_access_control(n_agents: int, run: str) -> dict:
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
                field: str, identity: str | None = None) -> None:
    if not allow:
        return
    subjects.append({"id": sender, field: [identity or sender]})
    ids = []
    for kind, key_exprs in allow.items():
        rid = f"{sender}:{kind}"
        rules.append({"id": rid, "permission": "allow", "flows": ["ingress"], "messages": [kind],
                      "key_exprs": key_exprs})
        ids.append(rid)
    policies.append({"id": f"from {sender}", "rules": ids, "subjects": [sender]})


def tls_section(name: str) -> dict:
    """The TLS settings of process ``name``: file names relative to the config file that holds them
    (``swarm_transport.session`` resolves them), so a folder of configs works wherever it is copied to."""
    key, cert = f"{name}.key", f"{name}.pem"
    return {"root_ca_certificate": "ca.pem",
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "enable_mtls": True, "verify_name_on_connect": True}


def process_config(name: str, n_agents: int, run: str, auth: str = "cert", password: str = "") -> dict:
    if auth == "cert":
        return {"transport": {"link": {"tls": tls_section(name)}},
                "access_control": access_control(name, n_agents, run)}
    if name == "env_server":    # the router: checks every client's password, enforces the whole ACL
        usrpwd = {"dictionary_file": "passwords.txt"}
        return {"mode": "router", "transport": {"auth": {"usrpwd": usrpwd}},
                "access_control": router_access_control(n_agents, run)}
    # a client: talks only to the router and listens on nothing; waits for the router at start (Zenoh's client
    # default is to give up at once)
    return {"mode": "client", "listen": {"endpoints": []}, "connect": {"timeout_ms": -1, "exit_on_failure": False},
            "transport": {"auth": {"usrpwd": {"user": name, "password": password}}}}


def private_folder(out: Path) -> Path:
    """``out``, created if need be, readable by its owner only (it holds private keys)."""
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    return out


def write_run_certs(out: Path, run_id: str, n_agents: int, hosts: list[str], days: int = 30,
                    ca_dir: Path | None = None, auth: str = "cert") -> list[str]:
    """Everything one run needs in ``out``: a fresh CA (or ``ca_dir``'s, whose key stays where it is: only its
    ``ca.pem`` is copied), a key and certificate per process with CN ``<name>@<run_id>``, and each process's
    Zenoh config; or, with ``auth="usrpwd"``, passwords.txt and the configs. Returns the process names.
    ValueError if ``out`` already holds a CA and ``ca_dir`` does not name it."""
    keys.check_run_id(run_id)
    private_folder(out)
    names = process_names(n_agents)
    passwords = {}
    if auth == "cert":
        if ca_dir is None:
            if (out / "ca.pem").exists() or (out / "ca.key").exists():
                raise ValueError(f"{out} already holds a CA: choose an empty folder, or name the CA to issue "
                                 f"from with --ca {out}")
            make_ca(out, days, cn=f"dpdac-swarm-ca {run_id}")
        else:
            missing = [f for f in ("ca.pem", "ca.key") if not (ca_dir / f).is_file()]
            if missing:
                raise ValueError(f"--ca {ca_dir}: no {' or '.join(missing)} there")
            if (ca_dir.resolve() != out.resolve()):
                shutil.copyfile(ca_dir / "ca.pem", out / "ca.pem")
        for name in names:
            make_leaf(out, name, hosts, days, cn=common_name(name, run_id), ca_dir=ca_dir)
    else:
        passwords = {name: secrets.token_urlsafe(18) for name in names if name != "env_server"}
        write_private(out / "passwords.txt", "".join(f"{n}:{p}\n" for n, p in passwords.items()))
    for name in names:
        conf = process_config(name, n_agents, run_id, auth, passwords.get(name, ""))
        write_private(out / f"{name}.json5", json.dumps(conf, indent=2) + "\n")
    return names


def write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make_certs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True,
                        help="folder for the CA, certificates and configs (made mode 0700; keep it out of the "
                             "checkout)")
    parser.add_argument("--agents", type=int, required=True, help="number of agents N (agent_0 .. agent_{N-1})")
    parser.add_argument("--host", action="append", default=[],
                        help="address the processes are reached at, as in the tls/<host>:<port> endpoints "
                             "(repeatable; every certificate names all of them; default 127.0.0.1)")
    parser.add_argument("--run-id", default="",
                        help="the run these certificates and ACLs are for (default: a fresh one, printed); pass "
                             "the same --run-id to run_swarm")
    parser.add_argument("--ca", type=Path, metavar="DIR",
                        help="issue from the CA in DIR (ca.pem, ca.key) instead of a new one")
    parser.add_argument("--days", type=int, default=30, help="certificate validity")
    parser.add_argument("--auth", choices=("cert", "usrpwd"), default="cert",
                        help="cert: TLS + mTLS, ACL by certificate CN (default); usrpwd: user/password "
                             "authentication, ACL by user name, no TLS")
    args = parser.parse_args(argv)
    if args.agents < 1:
        parser.error("--agents must be >= 1")
    run_id = args.run_id or "r" + secrets.token_hex(5)
    hosts = args.host or ["127.0.0.1"]
    try:
        names = write_run_certs(args.out, run_id, args.agents, hosts, args.days, args.ca, args.auth)
    except ValueError as err:
        parser.error(str(err))
    out = args.out.resolve()
    flags = (f"--secure --certs {out}" if args.auth == "cert"
             else f"--rendezvous tcp/{hosts[0]}:7447 --zenoh-config '{out}/{{name}}.json5'")
    print(f"wrote {'a CA, certificates and ' if args.auth == 'cert' else 'passwords.txt and '}{len(names)} "
          f"process configs for run {run_id} to {out}\nstart the run with:\n  python -m launch.run_swarm "
          f"--agents {args.agents} --run-id {run_id} {flags}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
