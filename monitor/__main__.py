"""``python -m monitor``: a read-only live monitor of a running swarm, as a web page on this host.

    python -m monitor --run-id RUN_ID --connect tcp/10.0.0.1:7447 --http-port 8765

It joins the run's Zenoh network as one more peer (connect to the env server's rendezvous, or any peer of the
run), needs no file of another host, and serves http://HOST:PORT/. ``run_swarm.py --monitor PORT`` starts one
beside the launcher. It shows what it hears from the moment it joins.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from pathlib import Path

from aiohttp import web

from monitor.child import http_port
from monitor.state import MonitorState
from monitor.web import make_app
from swarm_proto import keys
from swarm_proto.net import NetConfig
from swarm_transport import exit_process

log = logging.getLogger("monitor")


def endpoint(text: str) -> str:
    """An argparse type: a Zenoh endpoint such as tcp/10.0.0.1:7447."""
    proto, slash, rest = text.partition("/")
    if not slash or not proto.isalnum() or ":" not in rest:
        raise argparse.ArgumentTypeError(f"must be a Zenoh endpoint like tcp/127.0.0.1:7447, got {text!r}")
    return text


def run_id(text: str) -> str:
    try:
        return keys.check_run_id(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m monitor", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-id", required=True, type=run_id, help="the run to watch (config.json: run.run_id)")
    parser.add_argument("--connect", required=True, action="append", type=endpoint, metavar="ENDPOINT",
                        help="a Zenoh endpoint of the run, e.g. the env server's rendezvous (repeatable)")
    parser.add_argument("--listen", action="append", default=[], type=endpoint, metavar="ENDPOINT",
                        help="where this peer listens (default tcp/127.0.0.1:0; give this host's address when "
                             "the run spans hosts, so the other peers reach the monitor directly)")
    parser.add_argument("--http-host", default="127.0.0.1", help="address the page is served on (default %(default)s)")
    parser.add_argument("--http-port", type=http_port, default=8765, help="port of the page (default %(default)s)")
    parser.add_argument("--faults", type=Path, default=None, metavar="FAULTS_CSV",
                        help="a faults.csv to show (the launcher of this host writes RUN_DIR/faults.csv)")
    parser.add_argument("--lease-ms", type=int, default=NetConfig.lease_ms, help="Zenoh lease, as the run's")
    parser.add_argument("--zenoh-config", default="", help="a Zenoh JSON5 file whose settings win (TLS, ACL)")
    parser.add_argument("--poll-s", type=float, default=0.25, help="how often the event stream checks for news")
    return parser.parse_args(argv)


async def serve(args: argparse.Namespace, state: MonitorState) -> int:
    runner = web.AppRunner(make_app(state, poll_s=args.poll_s), shutdown_timeout=2.0, handle_signals=False,
                           access_log=None)
    await runner.setup()
    try:
        await web.TCPSite(runner, args.http_host, args.http_port).start()
    except OSError as err:
        print(f"monitor: cannot serve on {args.http_host}:{args.http_port}: {err.strerror or err}", file=sys.stderr)
        await runner.cleanup()
        return 2
    host, port = runner.addresses[0][:2]
    print(f"monitor: http://{host}:{port}/ (run {state.rid})", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    runner.app["closing"].set()
    await runner.cleanup()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s monitor %(levelname)s %(message)s")
    from monitor.node import MonitorNode   # (zenoh) after the flags are known good
    net = NetConfig(rendezvous=args.connect[0], connect=tuple(args.connect[1:]), listen=tuple(args.listen),
                    lease_ms=args.lease_ms, shared_memory=False, zenoh_config=args.zenoh_config,
                    round_timeout_s=min(3.0, args.lease_ms / 2000), topology_timeout_s=min(2.0, args.lease_ms / 2000))
    state = MonitorState(args.run_id)
    node = MonitorNode(state, net, args.faults)
    try:
        node.start()
    except Exception as err:  # noqa: BLE001 - a bad endpoint or config file: one line, not a traceback
        print(f"monitor: cannot join the run's network: {err}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(serve(args, state))
    finally:
        node.close()


if __name__ == "__main__":
    exit_process(main())
