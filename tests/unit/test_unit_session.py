"""The Zenoh session factory: our defaults, and a user's own config file taking precedence."""
import json

from swarm_proto.net import NetConfig
from swarm_transport.session import zenoh_config


def get(conf, key):
    return json.loads(conf.get_json(key))  # get_json returns JSON text


def test_defaults_peer_mode_explicit_endpoints_no_multicast_lease():
    net = NetConfig(rendezvous="tcp/127.0.0.1:17001", lease_ms=2500, shared_memory=False)
    agent = zenoh_config(net, is_rendezvous=False)
    assert get(agent, "mode") == "peer"
    assert get(agent, "scouting/multicast/enabled") is False
    assert get(agent, "transport/link/tx/lease") == 2500
    assert get(agent, "transport/shared_memory/enabled") is False
    assert get(agent, "connect/endpoints") == ["tcp/127.0.0.1:17001"]
    assert get(agent, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(agent, "transport/link/tx/queue/size/data") == 16   # a 1 MB push fits in the queue
    assert get(agent, "transport/link/tx/queue/size/control") == 2  # the other priorities keep Zenoh's default
    server = zenoh_config(net, is_rendezvous=True)
    assert get(server, "listen/endpoints") == ["tcp/127.0.0.1:17001"]
    assert get(server, "connect/endpoints") == []


def test_extra_endpoints_are_added():
    net = NetConfig(rendezvous="tcp/10.0.0.1:7447", listen=("tcp/10.0.0.2:7500",), connect=("tcp/10.0.0.3:7500",))
    conf = zenoh_config(net, is_rendezvous=False)
    assert get(conf, "listen/endpoints") == ["tcp/10.0.0.2:7500"]
    assert get(conf, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.3:7500"]


def test_user_config_file_wins_where_it_sets_something(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(json.dumps({"transport": {"link": {"tx": {"lease": 9000}}},
                                "scouting": {"multicast": {"enabled": True}}}))
    conf = zenoh_config(NetConfig(zenoh_config=str(path), lease_ms=2000), is_rendezvous=False)
    assert get(conf, "transport/link/tx/lease") == 9000          # the user's
    assert get(conf, "scouting/multicast/enabled") is True      # the user's
    assert get(conf, "mode") == "peer"                          # ours where the file is silent
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def test_agent_port_base_and_per_process_config_file(tmp_path):
    net = NetConfig(listen=("tcp/10.0.0.2:0",), agent_port_base=7500)
    assert get(zenoh_config(net, is_rendezvous=False, agent=3), "listen/endpoints") == ["tcp/10.0.0.2:7503"]
    assert get(zenoh_config(net, is_rendezvous=False), "listen/endpoints") == ["tcp/10.0.0.2:0"]  # not an agent
    (tmp_path / "agent_1.json5").write_text(json.dumps({"transport": {"link": {"tx": {"lease": 7777}}}}))
    per_agent = NetConfig(zenoh_config=str(tmp_path / "{name}.json5"))
    assert get(zenoh_config(per_agent, is_rendezvous=False, name="agent_1"), "transport/link/tx/lease") == 7777
