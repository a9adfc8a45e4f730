"""The benchmark's message floor (bench/floor.py) between two real processes over real Zenoh sessions on loopback:
every measured ping is answered once, and the figures it reports are the ones it measured."""
import pytest

from bench.floor import message_floor


@pytest.mark.timeout(120)
def test_every_measured_ping_is_answered_once_and_timed():
    res = message_floor(exchanges=200, warmup=20, timeout_s=30.0)
    assert "error" not in res, res
    assert res["exchanges"] == 200 and res["answered"] == 200   # warm-up pings are not counted as measured
    assert res["rtt_s"]["n"] == 200
    assert 0 < res["rtt_s"]["min"] <= res["rtt_s"]["median"] <= res["rtt_s"]["max"] < 5.0
    # both ends used CPU for the exchanges, and the sum is what the two ends report
    assert res["cpu_per_exchange_s_pinger"] > 0 and res["cpu_per_exchange_s_echo"] > 0
    assert res["cpu_per_exchange_s_both"] == pytest.approx(res["cpu_per_exchange_s_pinger"]
                                                           + res["cpu_per_exchange_s_echo"])


@pytest.mark.timeout(60)
def test_a_floor_that_cannot_finish_in_time_is_an_error_not_a_hang():
    res = message_floor(exchanges=10**7, warmup=20, timeout_s=3.0)   # far more exchanges than 3 s allow
    assert set(res) == {"error"} and "3.0 s" in res["error"], res
