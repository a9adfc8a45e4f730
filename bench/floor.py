"""The floor under every per-step figure: one small Zenoh message there and one back between two processes, with
the system's own session settings (``swarm_transport.open_session``) and a FIFO channel read by the main thread,
as the agents and the env server receive. A step costs each agent one such exchange (its Step in, its Action
out) and the env server the other end of it, so the round-trip time and the CPU per exchange of both ends are
what no design that sends one message per agent per step can go below on this machine, before any decoding,
acting or stepping of the env.

    python -m bench.floor            # prints the figures as JSON (the benchmark measures it in every run)
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from launch import spawn
from launch.common import free_port, stats

PING_BYTES = 800   # about one Step at N = 10 (obs 10 x 15, joint action 10 x 2, float32, plus the header)
PONG_BYTES = 40    # one Action
END = b"end"


def _session(port: int, listen: bool):
    from swarm_proto.net import NetConfig
    from swarm_transport import open_session
    return open_session(NetConfig(rendezvous=f"tcp/127.0.0.1:{port}"), name="floor", is_rendezvous=listen)


def _echo_main(port: int) -> None:
    """The other end: answer every ping with a pong; at the end print the CPU this process used while answering."""
    import zenoh

    from swarm_transport import BLOCK
    session = _session(port, listen=True)
    sub = session.declare_subscriber("floor/ping", zenoh.handlers.FifoChannel(1024))
    pub = session.declare_publisher("floor/pong", congestion_control=BLOCK)
    pong = b"p" * PONG_BYTES
    print("ready", flush=True)
    cpu0, answered = None, 0
    while True:
        sample = sub.recv()
        payload = sample.payload.to_bytes()
        if payload == END:
            break
        if payload[:1] == b"m":                   # a measured ping; the CPU counts from the first
            if cpu0 is None:
                cpu0 = time.process_time()
            answered += 1
        pub.put(pong)
    cpu = time.process_time() - (cpu0 if cpu0 is not None else time.process_time())
    print(json.dumps({"cpu_s": cpu, "answered": answered}), flush=True)
    session.close()


def _line(child, wanted) -> str | None:
    """The first line of the child's output (stderr included) that ``wanted`` accepts; None once it ends."""
    for raw in child.stdout:
        text = raw.decode(errors="replace").strip()
        if wanted(text):
            return text
    return None


def message_floor(exchanges: int = 3000, warmup: int = 300, timeout_s: float = 60.0) -> dict:
    """Median round trip and CPU per exchange (each end, all its threads) of ``exchanges`` ping-pongs; everything
    within ``timeout_s``, or an error."""
    import zenoh

    from bench.common import ROOT, child_env
    from swarm_transport import BLOCK
    port = free_port()
    child = spawn.start(spawn.module_command("bench.floor", "--echo", str(port)), stdout=spawn.PIPE,
                        env=child_env(), cwd=ROOT)
    session = None
    # neither recv() nor reading the child's output has a timeout: past the deadline the watchdog kills the child
    # (its output ends) and puts on our own pong key (our recv wakes), and the loops stop
    expired = threading.Event()

    def wake() -> None:
        expired.set()
        child.kill()
        if session is not None:
            session.put("floor/pong", END)
    watchdog = threading.Timer(timeout_s, wake)
    watchdog.start()
    try:
        if _line(child, lambda text: text == "ready") is None:
            return {"error": "the echo process did not start"}
        session = _session(port, listen=False)
        sub = session.declare_subscriber("floor/pong", zenoh.handlers.FifoChannel(1024))
        pub = session.declare_publisher("floor/ping", congestion_control=BLOCK)
        warm, ping = b"w" * PING_BYTES, b"m" * PING_BYTES   # only "m" pings are counted by the echo
        while sub.try_recv() is None:         # until the two sessions see each other's declarations
            if expired.is_set():
                return {"error": f"no pong within {timeout_s} s"}
            pub.put(warm)
            time.sleep(0.05)
        for _ in range(warmup):
            pub.put(warm)
            sub.recv()
            if expired.is_set():
                return {"error": f"the warm-up took more than {timeout_s} s"}
        while sub.try_recv() is not None:     # the answers to the pings put while the link came up
            pass
        rtts = []
        cpu0 = time.process_time()
        for _ in range(exchanges):
            t = time.perf_counter()
            pub.put(ping)
            sub.recv()
            rtts.append(time.perf_counter() - t)
            if expired.is_set():
                break
        cpu = time.process_time() - cpu0
        pub.put(END)
        echo = json.loads(_line(child, lambda text: text.startswith("{")) or "{}")
        if expired.is_set() or "cpu_s" not in echo:
            return {"error": f"the exchanges and the echo's report took more than {timeout_s} s"}
        return {"exchanges": exchanges, "answered": echo["answered"], "ping_bytes": PING_BYTES,
                "pong_bytes": PONG_BYTES, "rtt_s": stats(rtts),
                "cpu_per_exchange_s_pinger": cpu / exchanges,
                "cpu_per_exchange_s_echo": echo["cpu_s"] / max(echo["answered"], 1),
                "cpu_per_exchange_s_both": (cpu + echo["cpu_s"]) / exchanges}
    finally:
        watchdog.cancel()
        if session is not None:
            session.close()
        spawn.stop(child, grace_s=5.0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.floor", description=__doc__.split("\n\n")[0])
    p.add_argument("--echo", type=int, metavar="PORT", help=argparse.SUPPRESS)
    p.add_argument("--exchanges", type=int, default=3000)
    a = p.parse_args(argv)
    if a.echo:
        _echo_main(a.echo)
        return 0
    from launch.common import one_thread
    one_thread()
    print(json.dumps(message_floor(a.exchanges), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
