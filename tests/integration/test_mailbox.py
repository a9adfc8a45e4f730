"""The mailbox every process receives through (swarm_transport/mailbox.py), on real Zenoh sessions on loopback:
messages on the inbox key, events posted from other threads, the doorbell staying local, and waits that end."""
from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from launch.run_swarm import free_port
from swarm_transport import Mailbox
from swarm_transport.mailbox import SAMPLE

pytestmark = pytest.mark.timeout(60)


def session(listen: str, connect: str | None = None) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


@pytest.fixture
def pair():
    port = free_port()
    a = session(f"tcp/127.0.0.1:{port}")
    b = session("tcp/127.0.0.1:0", f"tcp/127.0.0.1:{port}")
    box = Mailbox(b, "t/b/**", "t/b/wake")
    try:
        yield a, b, box
    finally:
        box.close()
        b.close()
        a.close()


def wait_matching(pub, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, "the subscriber never became visible"
        time.sleep(0.02)


def test_a_wait_with_nothing_to_receive_ends_at_its_timeout(pair):
    _, _, box = pair
    for timeout_s in (0.003, 0.05, 0.3, 0.003):   # short ones too: the ticker is kicked, not waited for
        t = time.monotonic()
        assert box.get(timeout_s) is None
        took = time.monotonic() - t
        assert timeout_s <= took < timeout_s + 0.05, (timeout_s, took)
    assert box.get(0) is None   # zero: a look, not a wait


def test_messages_on_the_inbox_key_arrive_in_order_and_each_wake_counts(pair):
    a, _, box = pair
    pub = a.declare_publisher("t/b/x", congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matching(pub)
    blocked = box.blocked
    got = []
    for i in range(20):
        pub.put(str(i).encode())
        item = box.get(5.0)
        assert item is not None and item[0] == SAMPLE
        got.append(item[1].payload.to_bytes().decode())
    assert got == [str(i) for i in range(20)]
    assert box.blocked - blocked <= 20   # at most one wake-up per message
    pub.undeclare()


def test_an_event_posted_from_another_thread_wakes_a_blocked_wait(pair):
    _, _, box = pair
    threading.Timer(0.1, lambda: box.post("event", 42)).start()
    t = time.monotonic()
    item = box.get(5.0)
    while item is None:   # (a stale tick may end one wait early; the event still comes)
        item = box.get(5.0)
    assert item == ("event", 42) and time.monotonic() - t < 2.0
    # a burst of events is handed over in order
    for k in range(5):
        box.post("burst", k)
    assert [box.get(1.0) for _ in range(5)] == [("burst", k) for k in range(5)]


def test_the_doorbell_rings_only_its_own_process(pair):
    a, _, box = pair
    seen = []
    sub = a.declare_subscriber("t/b/**", lambda s: seen.append(str(s.key_expr)))
    time.sleep(0.3)
    box.post("event", 1)
    assert box.get(2.0) == ("event", 1)
    time.sleep(0.2)
    assert "t/b/wake" not in seen
    sub.undeclare()
