"""The swarm computes what the in-process reference computes (issue 16): the speed ratio of ``python -m bench``
compares the same algorithm, not a cheaper one.

A real 3-agent run (real processes, real Zenoh on loopback, no faults, generous timeouts) against the benchmark's
reference (``launch/inprocess.py``: the same env, N learners one after another in one process, a consensus round
per episode with ``swarm_consensus.mixing.mix``), both from the run's own config.json and seed. After 10 training iterations
every agent's actor, reward and cost critics (with targets) and λ agree with its in-process twin to 1e-5.

What makes them agree to the last bits rather than roughly: every random stream is the learner's own (its actor's
numpy sampling generator, its torch generator for the policy noise of (13)-(14), its replay sampling generator),
seeded from (run seed, agent) in both; the env's reset seeds come from (run seed, episode) in both; and a node mixes
its neighbours in index order, whatever order their parameters arrived in.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agent_node import checkpoint
from agent_node.config import LearnerConfig
from agent_node.learner import Learner
from agent_node.replay import EpisodeReplay
from launch.inprocess import consensus_step, play_episode
from swarm_helpers import FAST, config, id_list, launcher_log, rows, run
from swarm_proto.config import RunConfig, read_section
from swarm_tasks import make_env

pytestmark = pytest.mark.timeout(300)
EPISODES = 10


def reference(out) -> tuple[list[Learner], list[torch.Tensor]]:
    """The in-process reference, run on the swarm's own config.json: the learners after EPISODES iterations, and
    each actor's first-layer weights before them."""
    torch.set_num_threads(1)
    run_cfg = read_section(out / "config.json", "run", RunConfig)
    cfg = read_section(out / "config.json", "learner", LearnerConfig)
    density = config(out)["topology"]["density"]
    n, seed = run_cfg.n_agents, run_cfg.seed
    env = make_env(run_cfg.task, n_agents=n, max_cycles=run_cfg.episode_length)
    obs_dim = int(np.prod(env.observation_space(env.possible_agents[0]).shape))
    act_dim = int(np.prod(env.action_space(env.possible_agents[0]).shape))
    learners = [Learner(agent=i, n_agents=n, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg,
                        episode_length=run_cfg.episode_length, seed=seed * 7919 + i) for i in range(n)]
    for lr in learners:   # as AgentNode.build: one warm-up action before the clock starts
        lr.act(np.zeros(obs_dim, np.float32))
    initial = [lr.actor.state_dict()["mean.weight"].clone() for lr in learners]
    replays = [EpisodeReplay(cfg.buffer_size, run_cfg.episode_length, n, obs_dim, act_dim) for _ in range(n)]
    rngs = [np.random.default_rng([seed, 1000 + i + 1]) for i in range(n)]
    timing = {k: [] for k in ("reset", "act_all", "env_step", "episode", "steps")}
    for e in range(EPISODES):
        ep = play_episode(env, learners, e, seed, timing)
        for i in range(n):
            replays[i].add_episode(ep["obs"], ep["act"], ep["reward"][:, i], ep["cost"][:, i], ep["terminated"])
            if len(replays[i]) >= cfg.batch_size:
                for _ in range(cfg.gradient_steps):
                    learners[i].update(replays[i].sample(cfg.batch_size, rngs[i]))
        consensus_step(learners, e, seed, density)
    return learners, initial


def test_swarm_and_in_process_reference_agree_after_ten_training_iterations(tmp_path):
    out = tmp_path / "run"
    rc = run(out, "--agents", "3", "--episodes", str(EPISODES), "--seed", "5", *FAST)
    assert rc == 0, launcher_log(out)
    env = json.loads((out / "env_server.json").read_text())
    assert env["missing_actions"] == 0
    for i in range(3):   # nothing was lost, so both sides did the same rounds
        agent_rows = rows(out / f"agent_{i}.csv")
        assert [int(r["complete"]) for r in agent_rows] == [1] * EPISODES
        assert all(id_list(r["received_from"]) == id_list(r["neighbours"]) for r in agent_rows)
        assert int(agent_rows[-1]["gradient_steps"]) == EPISODES   # batch 25 = one episode: it trained every time

    twins, initial = reference(out)
    algo = config(out)["learner"]["algo"]
    worst = 0.0
    for i, twin in enumerate(twins):
        swarm = checkpoint.load(checkpoint.checkpoint_path(out, f"agent_{i}"), name=f"agent_{i}", algo=algo)["learner"]
        mine = twin.state_dict()
        assert twin.updates == int(swarm["updates"]) == EPISODES
        for net in ("actor", "q1", "q2", "q1_target", "q2_target", "qc", "qc_target"):
            assert swarm[net].keys() == mine[net].keys()
            for name, value in mine[net].items():
                diff = float((swarm[net][name] - value).abs().max())
                worst = max(worst, diff)
                assert diff <= 1e-5, (i, net, name, diff)
        lam_swarm, lam_ref = float(swarm["log_lambda"].exp()), float(mine["log_lambda"].exp())
        assert abs(lam_swarm - lam_ref) <= 1e-5, (i, lam_swarm, lam_ref)
        # and they did move: the swarm trained and mixed, these are not two copies of the initial weights
        assert float((swarm["actor"]["mean.weight"] - initial[i]).abs().max()) > 1e-4
    print(f"largest difference between the swarm and the in-process reference: {worst:.3g}")
