"""Config dataclasses <-> command-line flags <-> the run's ``config.json``, one mechanism for every process.

Each process owns one or more dataclasses whose fields carry a one-line help in ``metadata["help"]``.
The launcher turns them into flags, writes the resolved values to ``RUN_DIR/config.json`` (one section per
dataclass) and every process reads its sections back from that file, so a run folder always says exactly
what ran. Unknown keys are an error naming the key.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _parse_bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean, got {text!r}")


def _base_type(hint):
    """``float | None`` -> float; other hints unchanged."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return next(a for a in typing.get_args(hint) if a is not type(None))
    return hint


def _check_item(value: Any, item: type) -> bool:
    if item is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, item) and not (item is int and isinstance(value, bool))


def _check_type(cls: type, name: str, value: Any, hint) -> Any:
    optional = typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)
    base = _base_type(hint)
    if value is None and optional:
        return value
    if typing.get_origin(base) is tuple:
        item = (typing.get_args(base) or (str,))[0]
        if isinstance(value, (list, tuple)) and all(_check_item(v, item) for v in value):
            return tuple(float(v) if item is float else v for v in value)
    elif base is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    elif isinstance(value, base) and not (base is int and isinstance(value, bool)):
        return value
    raise ValueError(f"config key {name!r} of {cls.__name__} must be {getattr(base, '__name__', base)}, "
                     f"got {value!r}")


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = (),
                       flag_prefix: str = "") -> None:
    """One flag per field (``--<flag_prefix><field>``); defaults are left as None so that only what the user
    typed overrides."""
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(cls.__name__)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        base = _base_type(hints[f.name])
        kwargs: dict[str, Any] = {"default": None, "help": f.metadata.get("help", ""), "metavar": f.name.upper()}
        if typing.get_origin(base) in (list, tuple):
            kwargs.update(nargs="*", type=typing.get_args(base)[0] if typing.get_args(base) else str)
        elif base is bool:
            kwargs.update(type=_parse_bool, metavar="BOOL")
        elif base in (int, float, str):
            kwargs.update(type=base)
        if "choices" in f.metadata:
            kwargs["choices"] = f.metadata["choices"]
            del kwargs["metavar"]
        flags = [*f.metadata.get("aliases", ()), _flag(flag_prefix + f.name)]
        group.add_argument(*flags, dest=f"{cls.__name__}.{f.name}", **kwargs)


def overrides_from_args(ns: argparse.Namespace, cls: type) -> dict[str, Any]:
    prefix = f"{cls.__name__}."
    return {k[len(prefix):]: v for k, v in vars(ns).items() if k.startswith(prefix) and v is not None}


def build(cls: type[T], values: dict[str, Any], where: str = "") -> T:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown config key {unknown[0]!r} in {where or cls.__name__}"
                         f" (known: {', '.join(sorted(names))})")
    hints = typing.get_type_hints(cls)
    obj = cls(**{name: _check_type(cls, name, value, hints[name]) for name, value in values.items()})
    check = getattr(obj, "validate", None)
    if check:
        check()
    return obj


def write_atomic(path: Path, write: typing.Callable[[typing.BinaryIO], Any]) -> None:
    """Call ``write(fh)`` on ``<path>.tmp`` (binary), fsync it and rename it over ``path``: a reader, or a process
    killed halfway, sees the old file or the new one, whole, never a part. Shared by config.json, the agents'
    checkpoints and the launch tools' JSON files."""
    tmp = Path(f"{path}.tmp")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_config(path: Path, sections: dict[str, Any]) -> None:
    """Atomically write ``{section: dataclass}`` as JSON."""
    data = {name: dataclasses.asdict(obj) for name, obj in sections.items()}
    text = json.dumps(data, indent=2, sort_keys=True)
    write_atomic(path, lambda fh: fh.write(text.encode()))


def read_section(path: Path, section: str, cls: type[T]) -> T:
    with open(path) as fh:
        data = json.load(fh)
    if section not in data:
        raise ValueError(f"{path} has no section {section!r}")
    return build(cls, data[section], where=f"{path}:{section}")


def cost_threshold(sections: typing.Mapping[str, Any]) -> float | None:
    """The cost threshold b̄ a run trains against, whatever its algorithm: the ``linear`` section's when the run
    has one (the linear toy learner), else the ``learner`` section's. ``sections`` maps section names to config
    dataclasses or to their dicts (``config.json``, the env server's spec); None where no number is there."""
    section = sections.get("linear") or sections.get("learner")
    value = (section.get("cost_threshold") if isinstance(section, typing.Mapping)
             else getattr(section, "cost_threshold", None))
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


# Settings one process may choose for itself alone: its folder, its host's addresses and ports, how it uses
# shared memory, how long it waits to start, the loss injected at its own input, how often it checkpoints.
# Every other resolved setting must be the same for every process of a run (hosts launched with different flags
# would train on different tasks, networks or graphs): agents compare theirs with the env server's on joining.
HOST_SETTINGS = {
    "run": {"out_dir", "resume"},
    "net": {"agent_port_base", "connect", "listen", "multicast", "rendezvous", "shared_memory", "start_timeout_s",
            "transport_loss", "zenoh_config"},
    "learner": {"checkpoint_every", "checkpoint_buffer_episodes"},
    "security": {"certs_dir", "ca_dir"},    # launch/secure.py: where this host keeps its certificates
}


def shared_settings(path: Path) -> dict[str, dict[str, Any]]:
    """The settings of a config.json that every process of the run must share (all but HOST_SETTINGS)."""
    with open(path) as fh:
        data = json.load(fh)
    return {section: {k: v for k, v in values.items() if k not in HOST_SETTINGS.get(section, ())}
            for section, values in data.items() if isinstance(values, dict)}


def settings_differences(mine: dict[str, dict[str, Any]], theirs: dict[str, dict[str, Any]],
                         limit: int = 6) -> list[str]:
    """``["learner.hidden: 64 here, 256 there", ...]`` for every shared setting that differs (first ``limit``)."""
    out = []
    for section in sorted(set(mine) | set(theirs)):
        a, b = mine.get(section, {}), theirs.get(section, {})
        for key in sorted(set(a) | set(b)):
            if a.get(key, "<unset>") != b.get(key, "<unset>"):
                out.append(f"{section}.{key}: {a.get(key, '<unset>')!r} here, {b.get(key, '<unset>')!r} there")
    return out[:limit] + ([f"... and {len(out) - limit} more"] if len(out) > limit else [])


# the one list of task names: the paper's four (the experiment grid's and the results tables' order) and the toy
PAPER_TASKS = ("aggregation", "swapping", "formation", "formation3d")
BUILTIN_TASKS = (*PAPER_TASKS, "toy")


@dataclasses.dataclass
class RunConfig:
    """What every process of one run agrees on."""

    run_id: str = dataclasses.field(default="run", metadata={
        "help": "run id, part of every key (1-64 of [A-Za-z0-9_-.]); the launcher picks a fresh one"})
    task: str = dataclasses.field(default="formation", metadata={
        "help": "task the env server serves: aggregation, swapping, formation, formation3d, toy, or "
                "'package.module:factory' for any ParallelEnv keeping the cost/state contract "
                "(called as factory(n_agents=N, max_cycles=L, **task_kwargs))"})
    n_agents: int = dataclasses.field(default=3, metadata={"help": "number of agents N", "aliases": ("--agents",)})
    episodes: int = dataclasses.field(default=300, metadata={"help": "training episodes M (Table 2: 20000)"})
    episode_length: int = dataclasses.field(default=25, metadata={"help": "episode length L (Table 2: 25)"})
    seed: int = dataclasses.field(default=0, metadata={"help": "master seed of the run"})
    out_dir: str = dataclasses.field(default="runs/default", metadata={"help": "run folder", "aliases": ("--out",)})
    resume: bool = dataclasses.field(default=False, metadata={
        "help": "continue the run in out_dir (set by run_swarm --resume)"})

    def validate(self) -> None:
        from swarm_proto.keys import check_run_id
        check_run_id(self.run_id)
        if self.task not in BUILTIN_TASKS and not re.fullmatch(r"[\w.]+:\w+", self.task):
            raise ValueError(f"unknown task {self.task!r}: use one of {', '.join(BUILTIN_TASKS)} "
                             f"or 'package.module:factory'")
        if self.n_agents < 1 or self.episodes < 1 or self.episode_length < 1:
            raise ValueError("n_agents, episodes and episode_length must be >= 1")
