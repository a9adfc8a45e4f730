"""Steps per second of every swarm task at N = 3, 10, 50, beside mpe2's simple_spread (not a test).

Each cell steps one env for about `--seconds` with actions sampled beforehand from its own action
space (so sampling is not timed), resetting whenever the episode ends (every 25 steps; every step
for the one-step toy game). Run from the repository root: ``python -m bench.bench_tasks``.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Callable


from swarm_tasks import TASK_NAMES, make_env

logger = logging.getLogger("bench_tasks")

AGENT_COUNTS = (3, 10, 50)
N_PRESAMPLED_ACTIONS = 64


def steps_per_second(make: Callable[[], object], seconds: float) -> float:
    env = make()
    env.reset(seed=0)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(i)
    action_dicts = [
        {agent: env.action_space(agent).sample() for agent in env.possible_agents}
        for _ in range(N_PRESAMPLED_ACTIONS)
    ]
    steps, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for _ in range(25):
            if not env.agents:
                env.reset()
            env.step(action_dicts[steps % N_PRESAMPLED_ACTIONS])
            steps += 1
    env.close()
    return steps / elapsed


def simple_spread_maker() -> Callable[[int], Callable[[], object]] | None:
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    return lambda n: (lambda: simple_spread_v3.parallel_env(N=n, continuous_actions=True, max_cycles=25))


def main(seconds: float) -> None:
    rows: list[tuple[str, list[str]]] = []
    for name in TASK_NAMES:
        cells = []
        for n in AGENT_COUNTS:
            if name == "toy" and n % 2:
                cells.append("n/a (odd N)")
                continue
            cells.append(f"{steps_per_second(lambda: make_env(name, n), seconds):,.0f}")
        rows.append((name, cells))
    spread = simple_spread_maker()
    if spread is None:
        logger.info("mpe2 is not installed (pip install mpe2): simple_spread skipped")
    else:
        rows.append(("mpe2 simple_spread_v3", [f"{steps_per_second(spread(n), seconds):,.0f}" for n in AGENT_COUNTS]))
    header = f"{'task (env steps/s)':<24}" + "".join(f"{f'N={n}':>14}" for n in AGENT_COUNTS)
    lines = [header, "-" * len(header)] + [f"{name:<24}" + "".join(f"{c:>14}" for c in cells) for name, cells in rows]
    logger.info("\n%s", "\n".join(lines))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per cell")
    main(parser.parse_args().seconds)
