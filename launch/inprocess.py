"""The in-process reference swarm: the same env, the same networks and the same algorithm in one process on
one thread, with no Zenoh (used by ``launch/consensus_study.py``, the benchmark and
tests/integration/test_same_numbers.py; the benchmark's micro-measurements of the pieces are in
``bench/micro.py``).

Everything here is the system's own code (``agent_node.learner.Learner``, ``EpisodeReplay``,
``swarm_consensus.mixing.mix``, ``swarm_consensus.graph``, ``swarm_proto.messages``) called directly.
"""
from __future__ import annotations

import math
import time

import numpy as np

from launch.common import med, one_thread, stats
from swarm_tasks.contract import all_agents, make_task, reset_seed, stack_observations, step_costs, step_rewards

now = time.perf_counter
EPISODE_LENGTH = 25


def task_dims(task: str, n: int) -> tuple[int, int]:
    from swarm_tasks import make_env
    env = make_env(task, n_agents=n)
    a0 = env.possible_agents[0]
    return int(np.prod(env.observation_space(a0).shape)), int(np.prod(env.action_space(a0).shape))


def learner_config(task: str, hidden: int, critic: str = "mlp"):
    from agent_node.config import LearnerConfig
    cfg = LearnerConfig(hidden=hidden, critic=critic).resolved(task)
    cfg.validate()
    return cfg


def make_learners(n: int, task: str, hidden: int, seed: int, critic: str = "mlp"):
    from agent_node.learner import Learner
    obs_dim, act_dim = task_dims(task, n)
    cfg = learner_config(task, hidden, critic)
    # seeded as AgentNode.build seeds agent i
    learners = [Learner(agent=i, n_agents=n, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg,
                        episode_length=EPISODE_LENGTH, seed=seed * 7919 + i) for i in range(n)]
    for lr in learners:   # AgentNode.build warms each actor up once before the clock starts (one draw of its noise)
        lr.act(np.zeros(obs_dim, np.float32))
    return learners, cfg, obs_dim, act_dim


def one_learner(n: int, task: str, hidden: int, seed: int, agent: int = 0, critic: str = "mlp"):
    """Agent ``agent``'s Learner in an N-agent swarm (its critics see all N agents)."""
    from agent_node.learner import Learner
    obs_dim, act_dim = task_dims(task, n)
    cfg = learner_config(task, hidden, critic)
    return Learner(agent=agent, n_agents=n, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg, episode_length=EPISODE_LENGTH,
                   seed=seed * 7919 + agent), cfg, obs_dim, act_dim


def first_training_episode(batch: int, length: int = EPISODE_LENGTH) -> int:
    """Training starts once the buffer holds a batch; the buffer gets the episode before the update."""
    return max(0, math.ceil(batch / length) - 1)


def play_episode(env, learners, episode: int, seed: int, timing: dict) -> dict:
    """One episode as the env server and the agents play it: each step every agent's actor picks its action
    from its own observation (``Learner.act``), then the env steps; the reset seed is the env server's."""
    agents = env.possible_agents
    t0 = now()
    obs, _ = env.reset(seed=reset_seed(seed, episode))
    o = stack_observations(obs, agents)
    timing["reset"].append(now() - t0)
    obs_l, act_l, rew_l, cost_l, term_l = [o], [], [], [], []
    for t in range(EPISODE_LENGTH):
        ta = now()
        joint = np.stack([np.atleast_1d(np.asarray(lr.act(o[i]), np.float32)) for i, lr in enumerate(learners)])
        joint = np.clip(joint, -1.0, 1.0)
        tb = now()
        obs, rew, term, trunc, infos = env.step({a: joint[i] for i, a in enumerate(agents)})
        tc = now()
        timing["act_all"].append(tb - ta)
        timing["env_step"].append(tc - tb)
        o = stack_observations(obs, agents)
        obs_l.append(o)
        act_l.append(joint)
        rew_l.append(step_rewards(rew, agents))
        cost_l.append(step_costs(infos, agents))
        terminated = all_agents(term)
        term_l.append(terminated)
        if terminated or all_agents(trunc):
            break
    timing["episode"].append(now() - t0)
    timing["steps"].append(len(act_l))
    return {"obs": np.stack(obs_l), "act": np.stack(act_l), "reward": np.array(rew_l, np.float32),
            "cost": np.array(cost_l, np.float32), "terminated": np.array(term_l, bool)}


def consensus_step(learners, round_k: int, seed: int, density: float) -> None:
    """One synchronous consensus round among in-process learners: G_k = sample_graph(N, k, seed, random,
    density), Metropolis weights, every learner loads the mix of its own and its neighbours' vectors."""
    from swarm_consensus.mixing import mix
    from swarm_consensus.graph import metropolis_weights, neighbours_of, sample_graph
    vecs = [lr.consensus_vectors() for lr in learners]
    adj = sample_graph(len(learners), round_k, seed, "random", density)
    w = metropolis_weights(adj)
    for i, lr in enumerate(learners):
        nbrs, wts, self_w = neighbours_of(adj, w, i)
        if nbrs:   # as the agent node: an agent with no link this round keeps its vectors as they are
            mixed, _ = mix(vecs[i], {j: vecs[j] for j in nbrs}, dict(zip(nbrs, wts.tolist())), self_w)
            lr.load_consensus_vectors(mixed)


def training_iteration(n: int, *, task: str, hidden: int, seed: int, iterations: int, density: float = 0.4,
                       warmup: int = 2) -> dict:
    """N learners one after another in one process: play (every actor acts each step), store, one gradient
    step each, one synchronous consensus round on G_k with Metropolis weights (k = episode). The first
    ``first_training_episode`` episodes only fill the buffers and mix (as in a run: a round every episode); they
    give the step loop. With the same seed this computes what the swarm computes (tests/integration/
    test_same_numbers.py)."""
    from agent_node.replay import EpisodeReplay
    one_thread()
    learners, cfg, obs_dim, act_dim = make_learners(n, task, hidden, seed)
    env = make_task(task, n, EPISODE_LENGTH)
    replays = [EpisodeReplay(cfg.buffer_size, EPISODE_LENGTH, n, obs_dim, act_dim) for _ in range(n)]
    rngs = [np.random.default_rng([seed, 1000 + i + 1]) for i in range(n)]   # AgentNode's sampling rng
    play_t = {k: [] for k in ("reset", "act_all", "env_step", "episode", "steps")}
    prefill = first_training_episode(cfg.batch_size)
    for e in range(prefill):
        ep = play_episode(env, learners, e, seed, play_t)
        for i in range(n):
            replays[i].add_episode(ep["obs"], ep["act"], ep["reward"][:, i], ep["cost"][:, i], ep["terminated"])
        consensus_step(learners, e, seed, density)
    prefill_play = {k: list(v) for k, v in play_t.items()}
    iters = {k: [] for k in ("play", "train", "consensus", "total")}
    updates: list[list[float]] = [[] for _ in range(n)]
    train_play = {k: [] for k in play_t}
    for e in range(prefill, prefill + warmup + iterations):
        t0 = now()
        ep = play_episode(env, learners, e, seed, train_play)
        t1 = now()
        for i in range(n):
            replays[i].add_episode(ep["obs"], ep["act"], ep["reward"][:, i], ep["cost"][:, i], ep["terminated"])
            s = now()
            learners[i].update(replays[i].sample(cfg.batch_size, rngs[i]))
            updates[i].append(now() - s)
        t2 = now()
        consensus_step(learners, e, seed, density)
        t3 = now()
        if e >= prefill + warmup:
            for k, v in zip(("play", "train", "consensus", "total"), (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                iters[k].append(v)
    upd_med = [med(u[warmup:]) for u in updates]
    both = {k: prefill_play[k][1:] + train_play[k][warmup:] for k in play_t}   # episode 0 warms up
    steps = sum(both["steps"])
    return {
        "n": n, "iterations": len(iters["total"]), "prefill_episodes": prefill,
        "iteration_s": stats(iters["total"]), "play_s": stats(iters["play"]), "train_s": stats(iters["train"]),
        "consensus_s": stats(iters["consensus"]),
        "gradient_step_s_per_agent": upd_med, "gradient_steps_sum_s": float(sum(upd_med)),
        "step_loop": {
            "episodes": len(both["episode"]), "steps": steps,
            "step_s": sum(both["episode"]) / max(steps, 1),          # reset included, as in play_s
            "steps_per_s": steps / max(sum(both["episode"]), 1e-12),
            "env_step_s": med(both["env_step"]), "env_step_mean_s": float(np.mean(both["env_step"])),
            "reset_s": med(both["reset"]), "act_all_s": med(both["act_all"]),
            "env_per_step_s": (sum(both["env_step"]) + sum(both["reset"])) / max(steps, 1)},
        "replay_len": len(replays[0]),
    }
