"""Config dataclasses <-> flags <-> config.json, Table 2 values, and timeout validation."""

import argparse
import dataclasses
import json

import pytest

from agent_node import table2
from agent_node.config import LearnerConfig
from swarm_proto.config import (RunConfig, add_dataclass_args, build, cost_threshold, overrides_from_args,
                                read_section, settings_differences, shared_settings, write_config)
from swarm_proto.net import NetConfig


@dataclasses.dataclass
class Toy:
    name: str = dataclasses.field(default="a", metadata={"help": "a name"})
    count: int = dataclasses.field(default=1, metadata={"help": "a count", "aliases": ("-n",)})
    ratio: float = 0.5
    flag: bool = False
    endpoints: tuple[str, ...] = ()
    hosts: tuple[str, ...] = ("h1",)
    mode: str = dataclasses.field(default="x", metadata={"choices": ("x", "y")})


def _parser(*classes):
    parser = argparse.ArgumentParser()
    for cls in classes:
        add_dataclass_args(parser, cls)
    return parser


# --- build ---------------------------------------------------------------------------------------------------
def test_build_names_the_unknown_key():
    with pytest.raises(ValueError, match="'n_agentz'") as info:
        build(RunConfig, {"n_agentz": 3})
    assert "RunConfig" in str(info.value)
    with pytest.raises(ValueError, match="in here"):
        build(RunConfig, {"bogus": 1}, where="here")


def test_build_sets_values_and_validates():
    cfg = build(RunConfig, {"n_agents": 5, "seed": 9})
    assert (cfg.n_agents, cfg.seed, cfg.episodes) == (5, 9, 300)
    with pytest.raises(ValueError):
        build(RunConfig, {"n_agents": 0})
    with pytest.raises(ValueError, match="invalid run id"):
        build(RunConfig, {"run_id": "a/b"})


# --- config.json -----------------------------------------------------------------------------------------------
def test_write_config_and_read_section_round_trip_with_tuples(tmp_path):
    path = tmp_path / "config.json"
    toy = Toy(name="b", count=4, ratio=0.25, flag=True, endpoints=("tcp/1.2.3.4:7447", "udp/x:1"), hosts=())
    net = NetConfig(listen=("tcp/127.0.0.1:0",), round_timeout_s=1.5)
    write_config(path, {"toy": toy, "net": net, "run": RunConfig(n_agents=6)})
    assert not (tmp_path / "config.json.tmp").exists()
    data = json.loads(path.read_text())
    assert sorted(data) == ["net", "run", "toy"]
    assert data["toy"]["endpoints"] == ["tcp/1.2.3.4:7447", "udp/x:1"]  # JSON has lists
    back = read_section(path, "toy", Toy)
    assert back == toy
    assert isinstance(back.endpoints, tuple) and isinstance(back.hosts, tuple)
    assert read_section(path, "net", NetConfig) == net
    assert read_section(path, "run", RunConfig).n_agents == 6


def test_read_section_missing_section_and_unknown_key(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"run": {"n_agents": 2, "colour": "red"}}))
    with pytest.raises(ValueError, match="no section 'net'"):
        read_section(path, "net", NetConfig)
    with pytest.raises(ValueError, match="'colour'"):
        read_section(path, "run", RunConfig)


# --- flags -------------------------------------------------------------------------------------------------------
def test_overrides_only_contain_flags_the_user_gave():
    parser = _parser(Toy, RunConfig)
    assert overrides_from_args(parser.parse_args([]), Toy) == {}
    assert overrides_from_args(parser.parse_args([]), RunConfig) == {}
    ns = parser.parse_args(["-n", "3", "--ratio", "0.125", "--flag", "no", "--endpoints", "a", "b",
                            "--hosts", "--agents", "7", "--seed", "2", "--mode", "y"])
    assert overrides_from_args(ns, Toy) == {"count": 3, "ratio": 0.125, "flag": False, "endpoints": ["a", "b"],
                                            "hosts": [], "mode": "y"}
    assert overrides_from_args(ns, RunConfig) == {"n_agents": 7, "seed": 2}


def test_bool_flag_spellings_and_errors():
    parser = _parser(Toy)
    for text, value in (("1", True), ("true", True), ("YES", True), ("on", True), ("0", False), ("off", False)):
        assert overrides_from_args(parser.parse_args(["--flag", text]), Toy) == {"flag": value}
    with pytest.raises(SystemExit):
        parser.parse_args(["--flag", "maybe"])
    with pytest.raises(SystemExit):
        parser.parse_args(["--mode", "z"])  # not in choices


def test_learner_flags_skip_and_int_types():
    parser = argparse.ArgumentParser()
    add_dataclass_args(parser, RunConfig, skip=("run_id",))
    with pytest.raises(SystemExit):
        parser.parse_args(["--run-id", "x"])
    ns = parser.parse_args(["--episodes", "20", "--out", "runs/x"])
    assert overrides_from_args(ns, RunConfig) == {"episodes": 20, "out_dir": "runs/x"}


def test_optional_float_flag_is_parsed_as_float():
    ns = _parser(LearnerConfig).parse_args(["--lr-pi", "0.001", "--cost-threshold", "2"])
    over = overrides_from_args(ns, LearnerConfig)
    assert over == {"lr_pi": 0.001, "cost_threshold": 2.0}
    assert type(over["lr_pi"]) is float and type(over["cost_threshold"]) is float
    cfg = build(LearnerConfig, over).resolved("aggregation")
    assert (cfg.cost_threshold, cfg.lr_pi, cfg.lr_alpha) == (2.0, 0.001, 0.001)


def test_flags_become_a_built_config_with_tuples():
    ns = _parser(Toy).parse_args(["--endpoints", "a", "b", "-n", "2"])
    cfg = build(Toy, overrides_from_args(ns, Toy))
    assert cfg.endpoints == ("a", "b") and cfg.count == 2 and cfg.hosts == ("h1",)


def test_build_checks_value_types():
    assert build(LearnerConfig, {"lr_q": 1}).lr_q == 1.0  # an int is a fine float
    assert type(build(LearnerConfig, {"lr_q": 1}).lr_q) is float
    for bad in ({"n_agents": 2.5}, {"n_agents": True}, {"task": 3}, {"seed": "0"}):
        with pytest.raises(ValueError, match=repr(next(iter(bad)))):
            build(RunConfig, bad)
    with pytest.raises(ValueError):
        build(NetConfig, {"listen": "tcp/127.0.0.1:0"})  # a string is not a tuple of strings
    assert build(LearnerConfig, {"cost_threshold": None}).cost_threshold is None


@dataclasses.dataclass
class IntTuple:
    sizes: tuple[int, ...] = (1, 2)


def test_int_tuple_field_from_flags_and_json(tmp_path):
    ns = _parser(IntTuple).parse_args(["--sizes", "4", "5"])
    assert overrides_from_args(ns, IntTuple) == {"sizes": [4, 5]}
    assert build(IntTuple, overrides_from_args(ns, IntTuple)).sizes == (4, 5)
    path = tmp_path / "c.json"
    write_config(path, {"s": IntTuple(sizes=(3,))})
    assert read_section(path, "s", IntTuple).sizes == (3,)


# --- Table 2 ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("task, expected", [("aggregation", (0.0, 3e-4, 3e-5, 3e-4)),
                                            ("swapping", (0.0, 4e-4, 2e-5, 4e-4)),
                                            ("formation", (2.0, 4e-4, 3e-5, 4e-4))])
def test_resolved_gives_table2_values(task, expected):
    cfg = LearnerConfig().resolved(task)
    assert (cfg.cost_threshold, cfg.lr_pi, cfg.lr_lambda, cfg.lr_alpha) == expected
    assert table2.per_task(task) == expected


def test_learner_defaults_follow_table2():
    cfg = LearnerConfig()
    assert (cfg.lr_q, cfg.gamma, cfg.tau, cfg.log_lambda_init, cfg.log_alpha_init, cfg.target_entropy) == \
        (5e-3, 0.95, 0.01, 0.5, 0.0, -2.0)
    assert (cfg.buffer_size, cfg.batch_size, cfg.hidden) == (500_000, 256, 128)
    assert cfg.cost_threshold is None and cfg.lr_pi is None  # unresolved until the task is known


def test_resolved_keeps_explicit_values_and_ties_lr_alpha_to_lr_pi():
    cfg = LearnerConfig(cost_threshold=1.0, lr_pi=1e-3).resolved("aggregation")
    assert (cfg.cost_threshold, cfg.lr_pi, cfg.lr_lambda, cfg.lr_alpha) == (1.0, 1e-3, 3e-5, 1e-3)
    cfg = LearnerConfig(lr_alpha=5e-5).resolved("swapping")
    assert (cfg.lr_pi, cfg.lr_alpha) == (4e-4, 5e-5)
    assert LearnerConfig().resolved("toy").cost_threshold == 2.0  # other tasks take Formation's
    base = LearnerConfig()
    base.resolved("formation")
    assert base.cost_threshold is None  # resolving returns a copy


def test_one_cost_threshold_for_every_algorithm(tmp_path, capsys):
    from launch.run_swarm import parse_args
    base = ["--task", "toy", "--agents", "4", "--algo", "dpdac-linear", "--out", str(tmp_path / "r")]
    _, sections = parse_args(base)
    assert sections["linear"].cost_threshold == 4.0 == sections["learner"].cost_threshold == cost_threshold(sections)
    _, sections = parse_args([*base, "--cost-threshold", "2"])       # honoured, not silently ignored
    assert sections["linear"].cost_threshold == 2.0 == sections["learner"].cost_threshold
    _, sections = parse_args([*base, "--linear-cost-threshold", "1.5", "--cost-threshold", "1.5"])
    assert cost_threshold(sections) == 1.5
    with pytest.raises(SystemExit) as info:
        parse_args([*base, "--linear-cost-threshold", "1", "--cost-threshold", "2"])
    assert info.value.code == 2
    assert "--cost-threshold 2 and --linear-cost-threshold 1 disagree" in capsys.readouterr().err
    # the accessor reads dataclasses and config.json's dicts alike, the linear section first
    assert cost_threshold({"learner": LearnerConfig().resolved("swapping")}) == 0.0
    assert cost_threshold({"learner": {"cost_threshold": 2.0}, "linear": {"cost_threshold": 3}}) == 3.0
    assert cost_threshold({"learner": {"cost_threshold": "2"}}) is None and cost_threshold({}) is None


def test_learner_validate():
    LearnerConfig().validate()
    for bad in (dict(batch_size=0), dict(buffer_size=10, batch_size=20), dict(gamma=1.0), dict(gamma=0.0),
                dict(tau=1.5)):
        with pytest.raises(ValueError):
            LearnerConfig(**bad).validate()


# --- timeouts --------------------------------------------------------------------------------------------------
def test_net_config_rejects_round_timeout_not_below_lease():
    NetConfig().validate()  # 3.0 s and 2.0 s under a 4 s lease
    NetConfig(lease_ms=4000, round_timeout_s=3.99).validate()
    with pytest.raises(ValueError, match="round_timeout_s"):
        NetConfig(lease_ms=4000, round_timeout_s=4.0).validate()
    with pytest.raises(ValueError):
        NetConfig(lease_ms=2000, round_timeout_s=1.0, topology_timeout_s=2.5).validate()
    with pytest.raises(ValueError, match="action_timeout_s must be > 0"):
        NetConfig(action_timeout_s=0.0).validate()
    with pytest.raises(ValueError):
        build(NetConfig, {"round_timeout_s": 5.0})


def test_task_is_a_builtin_name_or_a_factory_path():
    from agent_node import table2
    from swarm_proto.config import BUILTIN_TASKS, PAPER_TASKS, RunConfig
    from swarm_tasks import TASK_NAMES
    assert TASK_NAMES is BUILTIN_TASKS and BUILTIN_TASKS == (*PAPER_TASKS, "toy")   # one list of names
    assert table2.TASKS == PAPER_TASKS   # Table 2 has a column for each paper task, in the same order
    assert build(RunConfig, {"task": "mypkg.envs:make_arena"}).task == "mypkg.envs:make_arena"
    with pytest.raises(ValueError, match="unknown task 'hover'"):
        build(RunConfig, {"task": "hover"})


def test_env_server_builds_a_task_from_a_factory_path():
    from swarm_tasks.contract import make_task
    env = make_task("swarm_tasks.formation:FormationEnv", n_agents=4, episode_length=7, task_kwargs="dim=3")
    assert len(env.possible_agents) == 4 and env.max_cycles == 7
    assert env.action_space("agent_0").shape == (3,)


def test_shared_settings_leave_out_what_each_host_chooses_and_name_what_differs(tmp_path):
    sections = {"run": RunConfig(n_agents=3, out_dir="runs/a"), "net": NetConfig(listen=("tcp/10.0.0.1:0",)),
                "learner": LearnerConfig(checkpoint_every=10)}
    write_config(tmp_path / "a.json", sections)
    here = shared_settings(tmp_path / "a.json")
    assert "out_dir" not in here["run"] and "listen" not in here["net"] and "checkpoint_every" not in here["learner"]
    assert here["run"]["n_agents"] == 3 and here["net"]["round_timeout_s"] == NetConfig().round_timeout_s
    # another host: its own folder, address and checkpoint cadence, the same run - nothing differs
    write_config(tmp_path / "b.json", {"run": RunConfig(n_agents=3, out_dir="runs/b"),
                                       "net": NetConfig(listen=("tcp/10.0.0.2:0",)),
                                       "learner": LearnerConfig(checkpoint_every=50)})
    assert settings_differences(here, shared_settings(tmp_path / "b.json")) == []
    # a host given another network size and graph density is named, setting by setting
    data = json.loads((tmp_path / "a.json").read_text())
    data["learner"]["hidden"] = 64
    data["topology"] = {"density": 0.5}
    (tmp_path / "c.json").write_text(json.dumps(data))
    there = shared_settings(tmp_path / "c.json")
    assert settings_differences(here, there) == [f"learner.hidden: {LearnerConfig().hidden!r} here, 64 there",
                                                 "topology.density: '<unset>' here, 0.5 there"]
    many = {"run": {f"k{i}": i for i in range(9)}}
    assert settings_differences({"run": {}}, many, limit=6)[-1] == "... and 3 more"
