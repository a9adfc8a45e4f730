"""Experiment configs: the paper's Table 2 per task (``agent_node/table2.py``), named as in the paper.

    load_config("formation", overrides={"M": 300, "D": 25})     -> the resolved config (a dict)
    load_config("formation", config_dir=Path("my_configs"))     -> the same from my_configs/formation.json
    to_flags(cfg)                                               -> the run_swarm flags that run it

``python -m launch.experiment_config --write DIR`` writes the table as one editable ``DIR/<task>.json`` per task.
A config file holds ``task``, an optional ``source`` (where the values come from) and one value per key of
``PARAMS``. Keys of the Table-2 part and of the setup part are required in the file; the optional keys take
the default listed below. Command-line overrides (``KEY=VALUE``) are parsed by the key's type. Any other key,
in a file or an override, is an error naming the key.

The one table that maps the paper's names to our run_swarm flags (``PARAMS``):

==================  =======================  =============================================================
key                 run_swarm flag           paper
==================  =======================  =============================================================
N                   --agents                 number of agents N (section 5: 10)
M                   --episodes               number of training episodes M (Table 2: 20000)
L                   --episode-length         episode length L (Table 2: 25)
b_bar               --cost-threshold         undiscounted cost threshold b̄ (Table 2)
l_Q                 --lr-q                   learning rate l_Q of the critics (Table 2)
l_pi                --lr-pi                  learning rate l_π of the actor (Table 2)
l_lambda            --lr-lambda              learning rate l_λ of the dual variable (Table 2)
l_alpha             --lr-alpha               learning rate l_α of the temperature (Table 2)
gamma               --gamma                  discount factor γ (Table 2)
tau                 --tau                    target smoothing coefficient τ (Table 2)
log_lambda_0        --log-lambda-init        initial value of log λ_i (Table 2)
log_alpha_0         --log-alpha-init         initial value of log α_i (Table 2)
H_0                 --target-entropy         target entropy H_0 (Table 2)
B                   --buffer-size            buffer size |B_i| in transitions (Table 2)
D                   --batch-size             batch size |D_i| (Table 2)
graph               --graph                  communication graph G_k: random / all / none (J.2, J.3)
density             --density                links per round / all N(N-1)/2 links (J.2: 18 of 45 = 0.4)
hidden              --hidden                 neurons per hidden layer (J.2: 128)
critic              --critic                 critic network: gnn (J.2: a GNN critic) or mlp
gradient_steps      --gradient-steps         gradient steps per episode (J.2: once after each episode)
w                   --shaping-weight         reward-shaping weight w of r - w c (J.6; dac-er-shaped only)
task_kwargs         --task-kwargs            extra task arguments, name=value,... (optional, default "")
checkpoint_every    --checkpoint-every       checkpoint every K episodes (optional, default 50; not in
                                             the paper)
lambda_update       --lambda-update          the dual step (optional, default adam-log: Adam on log λ,
                                             as these runs learn λ; projected: Algorithm 1 line 14, a
                                             projected gradient step on λ itself)
dual_states         --dual-states            what the dual step compares with b (optional, default
                                             buffer: (15) over the batch; start: the batch's episodes'
                                             first transitions only, for (8)'s s̃ ~ ρ)
==================  =======================  =============================================================
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent_node import table2
from agent_node.config import DUAL_STATES, LAMBDA_UPDATES
from launch.common import write_json

TASKS = table2.TASKS
TABLE2_SOURCE = "agent_node/table2.py"   # what a run records as its config file when it ran the paper's table
META_KEYS = ("task", "source")


class ConfigError(ValueError):
    """A config file or override that cannot be used; the message names the key."""


@dataclass(frozen=True)
class Param:
    key: str
    kind: type
    flag: str
    paper: str
    default: Any = None          # None: required in every config file


PARAMS: tuple[Param, ...] = (
    # Table 2
    Param("M", int, "--episodes", "number of training episodes M"),
    Param("L", int, "--episode-length", "episode length L"),
    Param("b_bar", float, "--cost-threshold", "undiscounted cost threshold b̄"),
    Param("l_Q", float, "--lr-q", "learning rate l_Q"),
    Param("l_pi", float, "--lr-pi", "learning rate l_π"),
    Param("l_lambda", float, "--lr-lambda", "learning rate l_λ"),
    Param("l_alpha", float, "--lr-alpha", "learning rate l_α"),
    Param("gamma", float, "--gamma", "discount factor γ"),
    Param("tau", float, "--tau", "target smoothing coefficient τ"),
    Param("log_lambda_0", float, "--log-lambda-init", "initial value of log λ_i"),
    Param("log_alpha_0", float, "--log-alpha-init", "initial value of log α_i"),
    Param("H_0", float, "--target-entropy", "target entropy H_0"),
    Param("B", int, "--buffer-size", "buffer size |B_i|"),
    Param("D", int, "--batch-size", "batch size |D_i|"),
    # section 5 and appendix J.2
    Param("N", int, "--agents", "number of agents N"),
    Param("graph", str, "--graph", "communication graph G_k (random, all, none)"),
    Param("density", float, "--density", "fraction of the N(N-1)/2 links per round (18 of 45)"),
    Param("hidden", int, "--hidden", "neurons per hidden layer"),
    Param("critic", str, "--critic", "critic network (gnn, mlp)"),
    Param("gradient_steps", int, "--gradient-steps", "gradient steps per episode"),
    # ablations and project settings (optional in a file)
    Param("w", float, "--shaping-weight", "reward-shaping weight w (J.6, dac-er-shaped only)", 0.0),
    Param("task_kwargs", str, "--task-kwargs", "extra task arguments name=value,...", ""),
    Param("checkpoint_every", int, "--checkpoint-every", "checkpoint every K episodes", 50),
    Param("lambda_update", str, "--lambda-update", "the dual step (adam-log, projected: Algorithm 1 line 14)",
          "adam-log"),
    Param("dual_states", str, "--dual-states", "what the dual step compares with b (buffer: (15); start: s_0 only)",
          "buffer"),
)
BY_KEY = {p.key: p for p in PARAMS}
TABLE2_KEYS = tuple(p.key for p in PARAMS[:14])
CHOICES = {"graph": ("random", "all", "none"), "critic": ("gnn", "mlp"), "lambda_update": LAMBDA_UPDATES,
           "dual_states": DUAL_STATES}
# Keys that may differ between a run folder and the grid asking for it: more (or fewer) episodes continue or
# finish the same run; how often it checkpoints does not change what it learns.
CONTINUABLE = ("M", "checkpoint_every")


def known_keys(where: str) -> str:
    return ", ".join([*([] if "override" in where else META_KEYS), *BY_KEY])


def _convert(key: str, value: Any, where: str) -> Any:
    if key not in BY_KEY:
        raise ConfigError(f"unknown config key {key!r}{where} (known: {known_keys(where)})")
    kind = BY_KEY[key].kind
    if isinstance(value, str) and kind is not str:   # an override typed on the command line
        text = value.strip()
        try:
            number = float(text)
        except ValueError:
            raise ConfigError(f"config key {key!r}{where} must be {kind.__name__}, got {text!r}") from None
        if kind is int and not number.is_integer():
            raise ConfigError(f"config key {key!r}{where} must be an integer, got {text!r}")
        value = int(number) if kind is int else number
    allowed = (int, float) if kind is float else kind
    if isinstance(value, bool) or not isinstance(value, allowed):
        raise ConfigError(f"config key {key!r}{where} must be {kind.__name__}, got {value!r}")
    value = kind(value)
    if key in CHOICES and value not in CHOICES[key]:
        raise ConfigError(f"config key {key!r}{where} must be one of {', '.join(CHOICES[key])}, got {value!r}")
    return value


def parse_overrides(items: Iterable[str] | Mapping[str, Any] | None) -> dict[str, Any]:
    """``["M=300", "D=25"]`` (or a mapping) -> {"M": 300, "D": 25}, each value of its key's type."""
    if items is None:
        return {}
    if isinstance(items, Mapping):
        return {k: _convert(k, v, " (override)") for k, v in items.items()}
    out: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"override {item!r} is not KEY=VALUE")
        out[key.strip()] = _convert(key.strip(), value, " (override)")
    return out


def config_path(task: str, config_dir: Path | None = None) -> Path | None:
    """Where ``task``'s config file is in ``config_dir``; None for the paper's own table."""
    return None if config_dir is None else Path(config_dir) / f"{task}.json"


def config_source(task: str, config_dir: Path | None = None) -> str:
    """What a run records as the origin of its config."""
    return f"{TABLE2_SOURCE}:{task}" if config_dir is None else str(config_path(task, config_dir))


def load_file(path: Path) -> dict[str, Any]:
    """One config file, checked: every key known, every required key present, every value typed."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"no config file {path}") from None
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path} is not JSON: {err}") from None
    return check(data, f" in {path}")


def check(data: Any, where: str) -> dict[str, Any]:
    """A config mapping checked: every key known, every required key present, every value typed."""
    if not isinstance(data, dict):
        raise ConfigError(f"the config{where} must be a JSON object")
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in META_KEYS:
            if not isinstance(value, str):
                raise ConfigError(f"config key {key!r}{where} must be a string")
            out[key] = value
        else:
            out[key] = _convert(key, value, where)
    if "task" not in out:
        raise ConfigError(f"config key 'task' missing{where}")
    if out["task"] not in TASKS:
        raise ConfigError(f"config key 'task'{where} must be one of {', '.join(TASKS)}, got {out['task']!r}")
    missing = [p.key for p in PARAMS if p.default is None and p.key not in out]
    if missing:
        raise ConfigError(f"config key {missing[0]!r} missing{where}")
    return out


def load_config(task: str | None = None, path: Path | None = None,
                overrides: Iterable[str] | Mapping[str, Any] | None = None,
                config_dir: Path | None = None) -> dict[str, Any]:
    """The resolved config of a task (the paper's table, ``config_dir/<task>.json`` or ``path``) with the
    overrides applied."""
    if path is None:
        if task is None:
            raise ConfigError("load_config needs a task or a path")
        if task not in TASKS:
            raise ConfigError(f"no config for task {task!r} (tasks: {', '.join(TASKS)})")
        path = config_path(task, config_dir)
    cfg = load_file(path) if path is not None else check(table2.config(task), f" of {TABLE2_SOURCE}")
    if task is not None and cfg["task"] != task:
        raise ConfigError(f"{path} is the config of task {cfg['task']!r}, not {task!r}")
    resolved = {"task": cfg["task"], "source": cfg.get("source", str(path))}
    for p in PARAMS:
        resolved[p.key] = cfg.get(p.key, p.default)
    resolved.update(parse_overrides(overrides))
    validate(resolved)
    return resolved


def validate(cfg: Mapping[str, Any]) -> None:
    for key in ("N", "M", "L", "D", "B", "hidden", "gradient_steps"):
        if cfg[key] < 1:
            raise ConfigError(f"config key {key!r} must be >= 1, got {cfg[key]}")
    if cfg["D"] > cfg["B"]:
        raise ConfigError(f"config key 'D' (batch size {cfg['D']}) must not exceed 'B' (buffer size {cfg['B']})")
    if not 0.0 <= cfg["density"] <= 1.0:
        raise ConfigError(f"config key 'density' must lie in [0, 1], got {cfg['density']}")
    if not 0.0 < cfg["gamma"] < 1.0:
        raise ConfigError(f"config key 'gamma' must lie in (0, 1), got {cfg['gamma']}")


def to_flags(cfg: Mapping[str, Any]) -> list[str]:
    """The run_swarm command-line flags of a resolved config (``--task`` first)."""
    flags = ["--task", cfg["task"]]
    for p in PARAMS:
        value = cfg[p.key]
        if p.default is not None and value == p.default:
            continue   # an optional key at its default: run_swarm's own default is the same value (tested)
        flags += [p.flag, repr(value) if isinstance(value, float) else str(value)]
    return flags


def differences(a: Mapping[str, Any], b: Mapping[str, Any], ignore: Iterable[str] = CONTINUABLE) -> list[str]:
    """Keys whose values differ between two resolved configs (``source`` and ``ignore`` left out). An optional
    key that one of them lacks (a folder made before the key existed) counts as its default."""
    skip = {"source", *ignore}
    keys = sorted((set(a) | set(b)) - skip)

    def value(cfg: Mapping[str, Any], k: str) -> Any:
        return cfg.get(k, BY_KEY[k].default if k in BY_KEY else None)
    return [k for k in keys if value(a, k) != value(b, k)]


def write_configs(out: Path) -> list[Path]:
    """The paper's table as one JSON file per task in ``out``, for editing and ``run_experiment --config-dir``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for task in TASKS:
        path = out / f"{task}.json"
        write_json(path, table2.config(task))
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m launch.experiment_config",
                                     description="Print the paper's config of a task, or write every task's "
                                                 "config as an editable JSON file.")
    parser.add_argument("task", nargs="?", choices=TASKS, help="print this task's config")
    parser.add_argument("--write", type=Path, metavar="DIR", help="write DIR/<task>.json for every task")
    args = parser.parse_args(argv)
    if args.write is None and args.task is None:
        parser.error("give a task to print, or --write DIR")
    if args.task is not None:
        print(json.dumps(load_config(args.task), indent=2))
    if args.write is not None:
        for path in write_configs(args.write):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
