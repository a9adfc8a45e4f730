"""The launcher's secure mode (``run_swarm --secure``): per-process certificates, TLS everywhere, the ACL of the run.

With ``--secure`` the launcher, before it starts anything:

* makes a fresh CA and, for every process of the run, a key and a certificate with CN ``<name>@<run id>`` and
  the run's Zenoh config (``launch/make_certs.py``), in ``<out>/certs/`` (mode 0700, keys 0600), outside the
  checkout unless ``--out`` is inside it (``runs/`` and ``certs/`` are ignored by git). The fresh CA's key is
  deleted once the certificates are signed: nobody can issue another identity of the run. ``--certs DIR`` uses a
  folder that ``make_certs`` wrote instead (one CA for the hosts of a multi-host run); ``--ca DIR`` issues fresh
  certificates from the CA in DIR;
* turns every endpoint (``--rendezvous``, ``--listen``, ``--connect``) into ``tls/``;
* checks what it can without the network, each failure one line naming the file and the reason: the files are
  there, each certificate is for this run's id and signed by the run's CA, and it names the address its process
  listens on (TLS checks that name on connect);
* writes every path absolute into config.json (``net.zenoh_config``, and the ``security`` section).

It is the default whenever an endpoint names an address other than loopback; ``--insecure`` opts out (a warning).

While the run goes, the children's output passes through :class:`LogWatch`, which counts what Zenoh refused,
by process and reason (``acl_denied``: a message or declaration dropped by the receiver's ACL;
``tls_handshake``: a TLS handshake that failed, on either side), keeps those counts in ``<out>/refused.json``
and in ``env_server.json`` (``refused``), and turns a certificate failure on a configured endpoint before the
first episode into the launcher's one-line reason to stop (instead of waiting out the start timeout).
"""
from __future__ import annotations

import dataclasses
import ipaddress
import json
import logging
import os
import re
import shutil
import threading
from collections import Counter
from pathlib import Path

from launch import spawn
from launch.common import write_json
from launch.make_certs import common_name, process_names, write_run_certs

log = logging.getLogger("run_swarm")

# What Zenoh must log for LogWatch: dropped messages (the interceptor chain says "Msg intercepted!" for each one it
# drops; the ACL's own decisions, one line per message allowed too, stay off), TLS failures (warnings of the TLS
# link), and connect failures (debug lines of the orchestrator, once per retry). A RUST_LOG of the user's wins.
RUST_LOG = ("warn,zenoh::net::routing::interceptor=trace,zenoh::net::routing::interceptor::access_control=off,"
            "zenoh::net::runtime::orchestrator=debug")
REASONS = ("acl_denied", "tls_handshake")


@dataclasses.dataclass
class SecurityConfig:
    """How the run's links are secured (the ``security`` section of config.json)."""

    mode: str = dataclasses.field(default="plain", metadata={"help": "plain, or tls (per-process certificates, mTLS "
                                                                     "and the run's ACL)"})
    certs_dir: str = dataclasses.field(default="", metadata={"help": "the folder of the run's certificates"})
    ca_dir: str = dataclasses.field(default="", metadata={"help": "the CA the certificates were issued from, if "
                                                                  "named (--ca)"})


def add_args(group) -> None:
    group.add_argument("--secure", action="store_true",
                       help="per-process certificates (a fresh CA for this run), TLS on every endpoint and an ACL "
                            "bound to the run id (default when an endpoint is not loopback)")
    group.add_argument("--insecure", action="store_true",
                       help="plain links even though an endpoint is not loopback (anyone who reaches the ports can "
                            "join the run and speak as any process)")
    group.add_argument("--certs", type=Path, metavar="DIR",
                       help="with --secure: the certificates and configs make_certs wrote for this run (the same "
                            "CA on every host)")
    group.add_argument("--ca", type=Path, metavar="DIR",
                       help="with --secure: issue this run's certificates from the CA in DIR (ca.pem, ca.key)")


# --- endpoints ------------------------------------------------------------------------------------------------
def endpoint_host(endpoint: str) -> str:
    """``tls/10.0.0.2:7447#iface=eth0`` -> ``10.0.0.2``; ``tcp/[::1]:7447`` -> ``::1``."""
    locator = endpoint.partition("#")[0].partition("/")[2]
    host = locator.rpartition(":")[0]
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def with_protocol(endpoint: str, protocol: str) -> str:
    return f"{protocol}/{endpoint.partition('/')[2]}"


def exposed(net) -> list[str]:
    """The endpoints of ``net`` that name an address other than loopback."""
    return [e for e in (net.rendezvous, *net.listen, *net.connect) if not is_loopback(endpoint_host(e))]


def certificate_hosts(net) -> list[str]:
    """The names every certificate of a run made here lists: every address of the endpoints, and loopback."""
    hosts = []
    for e in (net.rendezvous, *net.listen, *net.connect):
        host = endpoint_host(e)
        if host and not _unspecified(host) and host not in hosts:    # 0.0.0.0 is nobody's name
            hosts.append(host)
    return hosts + [h for h in ("127.0.0.1",) if h not in hosts]


# --- configure (at parse time: every error is one line) ----------------------------------------------------------
def configure(args, sections: dict, previous: dict, local_names: list[str]) -> SecurityConfig:
    """Decide the run's security from the flags (and, on --resume, the run's config.json ``previous``); switch the
    endpoints to tls and point ``net.zenoh_config`` at the per-process configs. Makes a given --zenoh-config path
    absolute in every mode. ValueError (one line) for a contradiction or a missing file."""
    net, run = sections["net"], sections["run"]
    if net.zenoh_config:
        net.zenoh_config = str(Path(net.zenoh_config).expanduser().resolve())
    before = previous.get("security", {})
    named = args.certs is not None or args.ca is not None
    if args.insecure and (args.secure or named):
        raise ValueError("--insecure contradicts --secure, --certs and --ca")
    if args.certs is not None and args.ca is not None:
        raise ValueError("--certs (certificates made already) and --ca (make them from this CA) exclude each other")
    open_to = exposed(net)
    secure = args.secure or named or (not args.insecure and (bool(open_to) or before.get("mode") == "tls"))
    if not secure:
        for name in local_names if net.zenoh_config else []:
            path = net.zenoh_config.replace("{name}", name)
            if not os.path.isfile(path):
                raise ValueError(f"--zenoh-config: {path} (for {name}) does not exist")
        if open_to:
            log.warning("WARNING: --insecure: %s %s not loopback, and the links are plain: anyone who reaches "
                        "them can join run %s as any process", ", ".join(open_to),
                        "is" if len(open_to) == 1 else "are", run.run_id)
        return SecurityConfig()
    if net.zenoh_config and before.get("mode") != "tls":
        raise ValueError("--secure writes each process's zenoh config itself: drop --zenoh-config (or use "
                         "--insecure --zenoh-config for a hand-made setup)")
    if "central" in local_names:
        raise ValueError("the secure mode covers the decentralized runs only (no certificate for 'central')")
    everything = set(args.roles) == {"env", "topology", "agents"} and len(args.agent_list) == run.n_agents
    generated = Path(run.out_dir).resolve() / "certs"
    if args.certs is not None:
        certs_dir = args.certs.expanduser().resolve()
        if certs_dir == generated:
            raise ValueError(f"--certs {args.certs}: the launcher makes {generated} itself; keep named certificates "
                             f"outside the run folder")
    elif args.ca is None and before.get("certs_dir") and Path(before["certs_dir"]) != generated:
        certs_dir = Path(before["certs_dir"])     # --resume of a run started with --certs
    else:
        certs_dir = None
    ca = args.ca or (Path(before["ca_dir"]) if before.get("ca_dir") else None)
    if certs_dir is None and ca is None and not everything:
        raise ValueError("a secure run over several hosts needs one CA for all of them: make the certificates "
                         "once with launch/make_certs.py --run-id ID --host ... and pass --certs DIR on each host "
                         "(or --ca DIR to issue them on each host from one CA)")
    net.rendezvous = with_protocol(net.rendezvous, "tls")
    net.listen = tuple(with_protocol(e, "tls") for e in net.listen)
    net.connect = tuple(with_protocol(e, "tls") for e in net.connect)
    if certs_dir is not None:
        check_certs(certs_dir, run.run_id, local_names, net)
        security = SecurityConfig("tls", str(certs_dir), "")
    else:   # made by make_certs() below, once the run folder exists
        ca = ca.expanduser().resolve() if ca is not None else None
        if ca is not None and not all((ca / f).is_file() for f in ("ca.pem", "ca.key")):
            raise ValueError(f"--ca {ca}: it needs ca.pem and ca.key")
        security = SecurityConfig("tls", str(generated), str(ca or ""))
    net.zenoh_config = str(Path(security.certs_dir) / "{name}.json5")
    return security


def make_certs(security: SecurityConfig, sections: dict) -> None:
    """Write a fresh CA (or use --ca's) and the run's certificates and configs into ``<out>/certs``, replacing
    what an earlier run left there: its identities must not carry over into this run."""
    certs = Path(security.certs_dir)
    if security.mode != "tls" or certs != Path(sections["run"].out_dir).resolve() / "certs":
        return      # plain, or certificates named with --certs
    if certs.exists():
        shutil.rmtree(certs)
    run, net = sections["run"], sections["net"]
    write_run_certs(certs, run.run_id, run.n_agents, certificate_hosts(net),
                    ca_dir=Path(security.ca_dir) if security.ca_dir else None)
    if not security.ca_dir:     # a fresh CA signs this run's certificates and no others: its key is not kept
        (certs / "ca.key").unlink()
    log.info("secure: a %s CA and %d certificates for run %s in %s", "named" if security.ca_dir else "fresh",
             len(process_names(run.n_agents)), run.run_id, certs)


# --- checks without the network ---------------------------------------------------------------------------------
def _openssl(*args: str) -> spawn.CompletedProcess:
    exe = shutil.which("openssl")
    if exe is None:
        raise ValueError("the secure mode needs the openssl command (e.g. apt-get install openssl)")
    return spawn.run([exe, *args], timeout=30)


def certificate_cn(path: Path) -> str:
    out = _openssl("x509", "-in", str(path), "-noout", "-subject", "-nameopt", "multiline").stdout
    m = re.search(r"commonName\s*=\s*(.+)", out)
    return m.group(1).strip() if m else ""


def names_host(path: Path, host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        flag = "-checkip"
    except ValueError:
        flag = "-checkhost"
    out = _openssl("x509", "-in", str(path), "-noout", flag, host).stdout
    return "does match" in out


def listen_hosts(name: str, net) -> list[str]:
    """The addresses process ``name`` listens on, which its certificate must name."""
    endpoints = [net.rendezvous] if name == "env_server" else list(net.listen) or ["tls/127.0.0.1:0"]
    return [h for h in map(endpoint_host, endpoints) if not _unspecified(h)]


def _unspecified(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


def check_certs(folder: Path, run_id: str, names: list[str], net) -> None:
    """The checks a TLS handshake would make later, made now: ValueError naming the file and the reason."""
    ca = folder / "ca.pem"
    for path in [ca, *(folder / f"{n}{ext}" for n in names for ext in (".pem", ".key", ".json5"))]:
        if not path.is_file():
            raise ValueError(f"--certs {folder}: {path.name} is missing (make the folder with launch/make_certs.py "
                             f"--run-id {run_id})")
    for name in names:
        cert = folder / f"{name}.pem"
        cn, want = certificate_cn(cert), common_name(name, run_id)
        if cn != want:
            raise ValueError(f"{cert}: CN {cn!r} is not {want!r}: these certificates are for another run (pass its "
                             f"--run-id, or make certificates for run {run_id})")
        verdict = _openssl("verify", "-CAfile", str(ca), str(cert))
        if verdict.returncode != 0:
            reason = (verdict.stderr or verdict.stdout).strip().splitlines()[-1:] or ["not signed by it"]
            raise ValueError(f"{cert}: not signed by the CA in {ca}: {reason[0]}")
        for host in listen_hosts(name, net):
            if not names_host(cert, host):
                raise ValueError(f"{cert}: does not name {host}, where {name} listens (TLS checks that name): make "
                                 f"the certificates with make_certs --host {host}")


# --- what Zenoh refused, from the children's logs ---------------------------------------------------------------
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_CONNECT = re.compile(r"Unable to connect to (configured peer )?(\S+?)! (.*?)(?: at /\S+)?(?:\.\. Retry in .*)?$")
_TLS_REASON = re.compile(r"(invalid peer certificate: .*|received fatal alert: \w+|invalid certificate.*)")


class LogWatch:
    """Copies each child's output into its log file and counts what Zenoh refused there, by process and reason.

    Counted: ``acl_denied`` (each "Msg intercepted!": a message or declaration the process's ACL dropped) and
    ``tls_handshake`` (a TLS warning of the listening side, or a connect that failed on a certificate). The first
    certificate failure on a configured endpoint is kept in ``fatal`` ("agent_0: TLS to tls/...: reason")."""

    def __init__(self, out: Path):
        self.path = out / "refused.json"
        self.lock = threading.Lock()
        self.counts: dict[str, Counter] = {}
        self.fatal: str | None = None
        self.threads: list[threading.Thread] = []

    def attach(self, name: str, stream, log_path: Path) -> None:
        thread = threading.Thread(target=self._pump, args=(name, stream, log_path), name=f"log-{name}", daemon=True)
        thread.start()
        self.threads.append(thread)

    def _count(self, name: str, reason: str) -> None:
        with self.lock:
            counter = self.counts.setdefault(name, Counter())
            first = not counter[reason]
            counter[reason] += 1
        if first:
            log.warning("%s refused an attempt (%s); counted in %s", name, reason, self.path)

    def _pump(self, name: str, stream, log_path: Path) -> None:
        with open(log_path, "a", buffering=1, errors="replace") as logf:
            for raw in iter(stream.readline, b""):
                line = _ANSI.sub("", raw.decode(errors="replace"))
                if "zenoh::net::routing::interceptor: Msg intercepted!" in line:
                    self._count(name, "acl_denied")
                    continue    # one line per dropped message would flood the log under attack
                connect = _CONNECT.search(line)
                if connect:
                    reason = _TLS_REASON.search(connect.group(3))
                    if reason:
                        self._count(name, "tls_handshake")
                        with self.lock:
                            if connect.group(1) and self.fatal is None:
                                self.fatal = f"{name}: TLS to {connect.group(2)} failed: {reason.group(1)}"
                    else:
                        continue    # not up yet, retried: Zenoh's own business
                elif " WARN " in line and "zenoh_link_tls" in line:
                    self._count(name, "tls_handshake")
                logf.write(line)
        stream.close()

    def snapshot(self) -> dict[str, dict[str, int]]:
        with self.lock:
            return {name: {r: c[r] for r in REASONS} for name, c in sorted(self.counts.items())}

    def write(self, names, final: bool = False) -> dict[str, dict[str, int]]:
        """refused.json (every process started here, zeros included); with ``final`` (every child has exited, so
        none is writing its own file), also the env server's ``refused`` in env_server.json."""
        counts = {name: {r: 0 for r in REASONS} for name in names}
        counts.update(self.snapshot())
        write_json(self.path, counts, sort_keys=True)
        env = self.path.parent / "env_server.json"
        if final and "env_server" in counts and env.exists():
            try:
                data = json.loads(env.read_text())
                data["refused"] = counts["env_server"]
                write_json(env, data, sort_keys=True)
            except (OSError, ValueError) as err:
                log.warning("could not add the refusals to %s: %s", env, err)
        return counts

    def close(self, timeout_s: float = 5.0) -> None:
        for thread in self.threads:
            thread.join(timeout_s)


def summary(counts: dict[str, dict[str, int]]) -> str:
    """``refused: env_server acl_denied 12, agent_0 tls_handshake 3`` or ``refused: nothing``."""
    parts = [f"{name} {reason} {n}" for name, c in counts.items() for reason, n in c.items() if n]
    return "refused: " + (", ".join(parts) if parts else "nothing")
