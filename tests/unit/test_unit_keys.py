"""Zenoh key expressions: builders, parsers and run id validation."""

import pytest

from swarm_proto import keys

RUN = "r1"


def test_fixed_keys():
    assert keys.env_step(RUN) == "dpdac/r1/env/step"
    assert keys.env_control(RUN) == "dpdac/r1/env/control"
    assert keys.env_ready(RUN, 4) == "dpdac/r1/env/ready/4"
    assert keys.env_ready(RUN, "*") == "dpdac/r1/env/ready/*"
    assert keys.env_spec(RUN) == "dpdac/r1/env/spec"
    assert keys.all_agent_actions(RUN) == "dpdac/r1/agent/*/action"
    assert keys.topology_all(RUN) == "dpdac/r1/topology/round/*/agent/*"
    assert keys.alive_agents(RUN) == "dpdac/r1/alive/agent/*"
    assert keys.alive(RUN, "env") == "dpdac/r1/alive/env"
    assert keys.alive(RUN, "topology") == "dpdac/r1/alive/topology"


@pytest.mark.parametrize("leaf, builder", [("reward", keys.agent_reward), ("action", keys.agent_action)])
def test_agent_keys_round_trip(leaf, builder):
    for agent in (0, 7, 123):
        key = builder(RUN, agent)
        assert key == f"dpdac/r1/agent/{agent}/{leaf}"
        assert keys.parse_agent_key(RUN, key, leaf) == agent


def test_parse_agent_key_rejects_other_shapes():
    bad = ["dpdac/r1/agent/3/action",      # other leaf
           "dpdac/r2/agent/3/reward",      # other run
           "dpdac/r1/agent/x/reward",      # not a number
           "dpdac/r1/agent/-1/reward",
           "dpdac/r1/agent//reward",
           "dpdac/r1/agent/reward",
           "dpdac/r1/agent/1/2/reward"]
    for key in bad:
        with pytest.raises(ValueError):
            keys.parse_agent_key(RUN, key, "reward")


def test_alive_agent_round_trip():
    key = keys.alive(RUN, "agent", 4)
    assert key == "dpdac/r1/alive/agent/4"
    assert keys.parse_alive_agent(RUN, key) == 4
    for bad in ("dpdac/r1/alive/env", "dpdac/r1/alive/agent/", "dpdac/r1/alive/agent/a", "dpdac/r2/alive/agent/4"):
        with pytest.raises(ValueError):
            keys.parse_alive_agent(RUN, bad)


def test_topology_key_round_trip():
    key = keys.topology_round(RUN, 12, 4)
    assert key == "dpdac/r1/topology/round/12/agent/4"
    assert keys.parse_topology_key(RUN, key) == (12, 4)
    for bad in ("dpdac/r1/topology/round/x/agent/4", "dpdac/r1/topology/round/1/agent/4/extra",
                "dpdac/r2/topology/round/1/agent/4", "dpdac/r1/topology/round/1"):
        with pytest.raises(ValueError):
            keys.parse_topology_key(RUN, bad)


def test_run_id_with_regex_metacharacters_is_escaped_in_topology_parser():
    # '.' in the run id must match only a literal '.'
    assert keys.parse_topology_key("a.b", "dpdac/a.b/topology/round/1/agent/2") == (1, 2)
    with pytest.raises(ValueError):
        keys.parse_topology_key("a.b", "dpdac/aXb/topology/round/1/agent/2")


def test_params_selector_round_trip():
    # the requester is the key's last chunk, so an ACL can tie it to the requester's certificate
    sel = keys.params_selector(RUN, owner=2, round_k=5, requester=1)
    assert sel == "dpdac/r1/agent/2/params/1?round=5"
    key, _, params = sel.partition("?")
    assert keys.parse_pair_key(RUN, key, "params") == (2, 1)
    assert keys.parse_selector_params(params) == {"round": "5"}
    assert keys.agent_params(RUN, 2, "*") == "dpdac/r1/agent/2/params/*"


def test_verdict_and_ready_keys_carry_their_sender():
    assert keys.agent_verdict(RUN, 0, 3) == "dpdac/r1/agent/0/verdict/3"
    assert keys.parse_pair_key(RUN, keys.agent_verdict(RUN, 0, 3), "verdict") == (0, 3)
    assert keys.parse_ready_key(RUN, keys.env_ready(RUN, 12)) == 12
    for bad in ("dpdac/r1/agent/0/verdict", "dpdac/r1/agent/0/verdict/x", "dpdac/r1/agent/0/params/01"):
        with pytest.raises(ValueError):
            keys.parse_pair_key(RUN, bad, bad.split("/")[4])
    with pytest.raises(ValueError):
        keys.parse_ready_key(RUN, "dpdac/r1/env/ready")


def test_parse_selector_params_forms():
    assert keys.parse_selector_params("round=3;from=2") == {"round": "3", "from": "2"}
    assert keys.parse_selector_params("round=3&from=2") == {"round": "3", "from": "2"}
    assert keys.parse_selector_params("") == {}
    assert keys.parse_selector_params("round=3;;flag") == {"round": "3", "flag": ""}
    assert keys.parse_selector_params("a=1=2") == {"a": "1=2"}


def test_check_run_id_accepts_valid_ids():
    for rid in ("run", "r0a1b2c3d4e5", "A-b_c.d", "x" * 64):
        assert keys.check_run_id(rid) == rid


@pytest.mark.parametrize("rid", ["a/b", "a*", "", "x" * 65, "a b", "a$b", "a?b", "a#b", "**"])
def test_check_run_id_rejects(rid):
    with pytest.raises(ValueError, match="invalid run id"):
        keys.check_run_id(rid)


def test_check_run_id_rejects_trailing_newline():
    with pytest.raises(ValueError):
        keys.check_run_id("abc\n")
