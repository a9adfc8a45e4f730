"""The grid of an experiment: one Entry per task × algorithm × seed (× swept setting), its run folder,
its resolved config and the run_swarm flags that run it."""
from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent_node.algorithms import algo as algo_spec
from launch.experiment_config import TASKS, ConfigError, config_source, load_config, parse_overrides, to_flags
from launch.experiment_plots import variant_label


# --- the grid ---------------------------------------------------------------------------------------------------
@dataclass
class Entry:
    """One run of the grid."""
    task: str
    algo: str
    seed: int
    run_dir: Path
    config: dict                      # resolved, in the paper's names
    overrides: dict = field(default_factory=dict)   # the variant's settings that differ from the task's config
    config_file: str = ""
    sets: dict = field(default_factory=dict)        # the grid's overrides of every run (--set)

    @property
    def label(self) -> str:
        return variant_label(self.algo, self.overrides)

    @property
    def name(self) -> str:
        return f"{self.task}/{self.label}/seed{self.seed}"

    @property
    def episodes(self) -> int:
        return int(self.config["M"])

    def flags(self) -> list[str]:
        return [*to_flags(self.config), "--algo", self.algo, "--seed", str(self.seed), "--out", str(self.run_dir)]

    def record(self) -> dict:
        return {"task": self.task, "algo": self.algo, "seed": self.seed, "label": self.label,
                "overrides": self.overrides, "grid_overrides": self.sets, "config": self.config,
                "config_file": self.config_file, "run_swarm_flags": self.flags()}


def make_entry(task: str, algo: str, seed: int, out: Path, variant: Mapping[str, Any] | None = None,
               sets: Mapping[str, Any] | Iterable[str] | None = None, config_dir: Path | None = None) -> Entry:
    """The run of ``algo`` on ``task`` with ``seed``: the task's config, then ``sets`` (every run of the grid),
    then ``variant`` (this run's own settings; those equal to the task's config drop out of its label)."""
    spec = algo_spec(algo)
    if spec.linear:
        raise ConfigError(f"{algo} runs on the toy task only: use launch/toy_study.py or run_swarm --task toy")
    sets = parse_overrides(sets)
    variant = parse_overrides(variant)
    base = load_config(task, overrides=sets, config_dir=config_dir)
    cfg = load_config(task, overrides={**sets, **variant}, config_dir=config_dir)
    if cfg["w"] and not spec.shaped:
        raise ConfigError(f"config key 'w' (reward shaping) applies to dac-er-shaped only, not {algo}")
    own = {k: cfg[k] for k in sorted(variant) if cfg[k] != base[k]}
    run_dir = Path(out) / task / variant_label(algo, own) / f"seed{seed}"
    return Entry(task, algo, int(seed), run_dir, cfg, own, config_source(task, config_dir), dict(sets))


def parse_sweeps(items: Iterable[str] | None) -> dict[str, list[str]]:
    """``["graph=random,all,none"]`` -> {"graph": ["random", "all", "none"]}."""
    out: dict[str, list[str]] = {}
    for item in items or ():
        key, eq, values = item.partition("=")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not eq or not key.strip() or not vals:
            raise ConfigError(f"sweep {item!r} is not KEY=V1,V2,...")
        parse_overrides({key.strip(): v for v in vals[:1]})   # names an unknown key at once
        out[key.strip()] = vals
    return out


def expand_grid(tasks: Iterable[str], algos: Iterable[str], seeds: Iterable[int], out: Path,
                sets: Iterable[str] | Mapping[str, Any] | None = None,
                sweeps: Mapping[str, list] | None = None, config_dir: Path | None = None) -> list[Entry]:
    """Every (task, algorithm, variant, seed), in that nesting order; a sweep's values are its variants."""
    sweeps = dict(sweeps or {})
    keys = list(sweeps)
    variants = [dict(zip(keys, combo)) for combo in itertools.product(*(sweeps[k] for k in keys))] or [{}]
    entries, seen = [], set()
    for task in tasks:
        if task not in TASKS:
            raise ConfigError(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
        for algo in algos:
            for variant in variants:
                for seed in seeds:
                    e = make_entry(task, algo, seed, out, variant, sets, config_dir)
                    if e.run_dir not in seen:
                        seen.add(e.run_dir)
                        entries.append(e)
    return entries
