"""Zenoh key expressions: builders, parsers and run id validation."""

import pytest

from swarm_proto import keys

RUN = "r1"


def test_fixed_keys():
    assert keys.env_inbox(RUN) == "dpdac/r1/env/**"
    assert keys.env_wake(RUN) == "dpdac/r1/env/wake"
    assert keys.env_ready(RUN, 4) == "dpdac/r1/env/ready/4"
    assert keys.env_action(RUN, 4) == "dpdac/r1/env/action/4"
    assert keys.env_spec(RUN) == "dpdac/r1/env/spec"
    assert keys.agent_inbox(RUN, 3) == "dpdac/r1/agent/3/**"
    assert keys.agent_inbox(RUN, "*") == "dpdac/r1/agent/*/**"
    assert keys.agent_wake(RUN, "central") == "dpdac/r1/agent/central/wake"
    assert keys.agent_control(RUN, "*") == "dpdac/r1/agent/*/control"
    assert keys.topology_control(RUN) == "dpdac/r1/topology/control"
    assert keys.topology_all(RUN) == "dpdac/r1/topology/round/*/agent/*"
    assert keys.alive_agents(RUN) == "dpdac/r1/alive/agent/*"
    assert keys.alive(RUN, "env") == "dpdac/r1/alive/env"
    assert keys.alive(RUN, "topology") == "dpdac/r1/alive/topology"


def test_everything_addressed_to_a_process_lies_under_its_inbox():
    """One subscriber per process receives all of its messages (swarm_transport.Mailbox)."""
    def inside(key, inbox):
        head = inbox[:-len("**")]
        return key.startswith(head) or (inbox.split("/")[3] == "*" and key.split("/")[:3] == inbox.split("/")[:3])
    for key in (keys.agent_step(RUN, 3), keys.agent_params(RUN, 3, 1), keys.agent_verdict(RUN, 3, 1),
                keys.agent_control(RUN, 3), keys.agent_wake(RUN, 3)):
        assert inside(key, keys.agent_inbox(RUN, 3)), key
        assert not inside(key, keys.agent_inbox(RUN, 4)), key
    for key in (keys.env_action(RUN, 2), keys.env_ready(RUN, 2), keys.env_wake(RUN)):
        assert inside(key, keys.env_inbox(RUN)), key
    # nothing an agent says lands in its own inbox
    for key in (keys.env_action(RUN, 3), keys.env_ready(RUN, 3), keys.agent_params(RUN, 1, 3)):
        assert not inside(key, keys.agent_inbox(RUN, 3)), key


def test_agent_step_key_round_trip():
    for agent in (0, 7, 123):
        key = keys.agent_step(RUN, agent)
        assert key == f"dpdac/r1/agent/{agent}/step"
        assert keys.parse_agent_key(RUN, key, "step") == agent


@pytest.mark.parametrize("leaf, builder", [("action", keys.env_action), ("ready", keys.env_ready)])
def test_env_keys_carry_their_sender(leaf, builder):
    for agent in (0, 7, 123):
        assert keys.parse_env_key(RUN, builder(RUN, agent), leaf) == agent
    for bad in (f"dpdac/r1/env/{leaf}", f"dpdac/r1/env/{leaf}/01", f"dpdac/r1/env/{leaf}/x", f"dpdac/r2/env/{leaf}/1",
                f"dpdac/r1/env/{leaf}/1/2"):
        with pytest.raises(ValueError):
            keys.parse_env_key(RUN, bad, leaf)


def test_parse_agent_key_rejects_other_shapes():
    bad = ["dpdac/r1/agent/3/control",     # other leaf
           "dpdac/r2/agent/3/step",        # other run
           "dpdac/r1/agent/x/step",        # not a number
           "dpdac/r1/agent/-1/step",
           "dpdac/r1/agent/01/step",
           "dpdac/r1/agent//step",
           "dpdac/r1/agent/step",
           "dpdac/r1/agent/1/2/step"]
    for key in bad:
        with pytest.raises(ValueError):
            keys.parse_agent_key(RUN, key, "step")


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


def test_params_and_verdict_keys_carry_their_sender():
    # the sender is the key's last chunk, so an ACL can tie it to the sender's certificate
    assert keys.agent_params(RUN, 2, 1) == "dpdac/r1/agent/2/params/1"
    assert keys.parse_pair_key(RUN, keys.agent_params(RUN, 2, 1), "params") == (2, 1)
    assert keys.agent_verdict(RUN, 0, 3) == "dpdac/r1/agent/0/verdict/3"
    assert keys.parse_pair_key(RUN, keys.agent_verdict(RUN, 0, 3), "verdict") == (0, 3)
    for bad in ("dpdac/r1/agent/0/verdict", "dpdac/r1/agent/0/verdict/x", "dpdac/r1/agent/0/params/01"):
        with pytest.raises(ValueError):
            keys.parse_pair_key(RUN, bad, bad.split("/")[4])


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
