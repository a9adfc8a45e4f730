"""The in-process references: the same env, the same networks and the same algorithm in one process on one
thread, with no Zenoh; and micro-measurements of the pieces (env step, actor inference, gradient step,
consensus arithmetic, message codec, replay memory, checkpoint).

Everything here is the system's own code (``agent_node.learner.Learner``, ``EpisodeReplay``,
``swarm_consensus.mixing.mix``, ``swarm_consensus.graph``, ``swarm_proto.messages``) called directly.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import med, one_thread, stats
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


# --- micro-measurements ----------------------------------------------------------------------------------
def torch_actor(actor):
    """The GaussianActor's sampling forward pass in torch, on one observation (how agents acted before
    ``Learner.act`` became a numpy forward pass): the reference for the numpy one."""
    import torch

    @torch.no_grad()
    def act(o):
        return actor.sample(torch.as_tensor(o).unsqueeze(0))[0].squeeze(0).numpy()
    return act


def actor_inference(task: str, hidden: int, seed: int, calls: int = 400) -> dict:
    """Learner.act (numpy, as the node acts) and a torch forward of the same actor, warm and after a 5 ms
    sleep (a process woken for every step, as the agents are)."""
    one_thread()
    lr, _, obs_dim, _ = one_learner(1, task, hidden, seed)
    o = np.random.default_rng(0).standard_normal(obs_dim).astype(np.float32)
    out = {}
    for name, fn in (("torch", torch_actor(lr.actor)), ("numpy", lr.act)):
        for _ in range(50):
            fn(o)
        t = now()
        for _ in range(calls):
            fn(o)
        out[f"{name}_warm_s"] = (now() - t) / calls
        woken = []
        for _ in range(max(20, calls // 10)):
            time.sleep(0.005)
            t = now()
            fn(o)
            woken.append(now() - t)
        out[f"{name}_woken_s"] = med(woken)
    return out


def critic_step_ratio(n: int, *, task: str, hidden: int, seed: int, repeats: int, steps: int = 3) -> dict:
    """One full DPDAC-ER gradient step (Learner.update) with the GNN critic vs the MLP critic, timed in turns
    on the same batch; the paired median ratio."""
    from agent_node.learner import Learner
    from bench.bench_critic import random_batch
    one_thread()
    obs_dim, act_dim = task_dims(task, n)
    batch_size = learner_config(task, hidden).batch_size
    made = {c: Learner(agent=0, n_agents=n, obs_dim=obs_dim, act_dim=act_dim, cfg=learner_config(task, hidden, c),
                       episode_length=EPISODE_LENGTH, seed=seed) for c in ("mlp", "gnn")}
    batch = random_batch(np.random.default_rng(seed), batch_size, n, obs_dim, act_dim)
    for lr in made.values():
        for _ in range(3):
            lr.update(batch)
    samples = {c: [] for c in made}
    for _ in range(repeats):
        for c, lr in made.items():
            t = now()
            for _ in range(steps):
                lr.update(batch)
            samples[c].append((now() - t) / steps)
    paired = [g / m for g, m in zip(samples["gnn"], samples["mlp"])]
    return {"n": n, "mlp_step_s": med(samples["mlp"]), "gnn_step_s": med(samples["gnn"]),
            "ratio_paired_median": med(paired), "repeats": repeats, "steps_per_repeat": steps}


def round_compute(n: int, *, task: str, hidden: int, seed: int, density: float = 0.4, reps: int = 20) -> dict:
    """CPU cost of the arithmetic and codec of one agent's round, without transport: consensus_vectors, encode
    of Params, decode+checks of each neighbour's (mean degree), mix, load_consensus_vectors, and the digest
    (Sketch) of the ready report."""
    from swarm_consensus.sketch import Sketch
    from swarm_consensus.mixing import mix
    from swarm_proto.messages import Params, decode, encode
    from swarm_consensus.graph import n_links
    one_thread()
    lr, _, _, _ = one_learner(n, task, hidden, seed)
    degree = max(1, round(2 * n_links(n, density) / n))
    timings = {k: [] for k in ("vectors", "encode", "decode_check", "mix", "load", "digest")}
    sketch = None
    for _ in range(reps):
        t = now()
        own = lr.consensus_vectors()
        timings["vectors"].append(now() - t)
        t = now()
        payload = encode(Params(round=1, tensors=own), "bench", 1)
        timings["encode"].append(now() - t)
        t = now()
        got = {}
        for j in range(degree):
            msg = decode(payload, Params, "bench", 1)
            for arr in msg.tensors.values():
                float(np.linalg.norm(arr))
            got[j + 1] = msg.tensors
        timings["decode_check"].append(now() - t)
        t = now()
        mixed, _ = mix(own, got, {j: 1.0 / (degree + 1) for j in got}, 1.0 / (degree + 1))
        timings["mix"].append(now() - t)
        t = now()
        lr.load_consensus_vectors(mixed)
        timings["load"].append(now() - t)
        t = now()
        flat = np.concatenate([v.astype(np.float64) for _, v in sorted(lr.consensus_vectors().items())])
        if sketch is None:
            sketch = Sketch(len(flat), 256)
        sketch(flat)
        timings["digest"].append(now() - t)
    out = {f"{k}_s": med(v[2:]) for k, v in timings.items()}
    out.update(degree=degree, payload_bytes=len(payload), floats=int(sum(v.size for v in own.values())))
    out["round_cpu_s"] = sum(out[f"{k}_s"] for k in timings if k != "digest")
    return out


def codec_lists_vs_raw(floats: int) -> dict:
    """Packing cost of a parameter vector as msgpack raw float32 bytes (what the system does) vs a float list."""
    import msgpack
    v = np.random.default_rng(0).standard_normal(floats).astype(np.float32)
    t = now()
    for _ in range(5):
        msgpack.packb(v.tobytes())
    raw = (now() - t) / 5
    t = now()
    for _ in range(2):
        msgpack.packb(v.tolist())
    lists = (now() - t) / 2
    return {"raw_bytes_s": raw, "float_list_s": lists, "ratio": lists / raw}


def replay_memory(n: int, *, task: str, hidden: int) -> dict:
    """EpisodeReplay.nbytes at the configured capacity against the lower bound for the transitions it can hold
    (each observation once: L+1 joint observations per episode of L transitions, plus each transition's joint
    action, own reward, cost and terminal flag), and against storing o_t and o_{t+1} per transition."""
    from agent_node.replay import EpisodeReplay
    obs_dim, act_dim = task_dims(task, n)
    cfg = learner_config(task, hidden)
    L = EPISODE_LENGTH
    rb = EpisodeReplay(cfg.buffer_size, L, n, obs_dim, act_dim)
    slots = rb.slots
    transitions = slots * L
    obs_b, act_b = n * obs_dim * 4, n * act_dim * 4
    per_transition_scalars = 4 + 4 + 1
    lower = slots * (L + 1) * obs_b + transitions * (act_b + per_transition_scalars)
    twice = transitions * (2 * obs_b + act_b + per_transition_scalars)
    return {"n": n, "capacity_transitions": transitions, "slots": slots, "nbytes": rb.nbytes(),
            "lower_bound_bytes": lower, "ratio_to_lower_bound": rb.nbytes() / lower,
            "obs_twice_bytes": twice, "ratio_obs_twice_to_lower_bound": twice / lower,
            "bytes_per_transition": rb.nbytes() / transitions}


def checkpoint_cost(n: int, *, task: str, hidden: int, seed: int, reps: int = 3) -> dict:
    """AgentNode.save_checkpoint (learner, optimizers, the last 200 buffer episodes, fsync) on a node whose
    buffer holds 200 episodes; the system writes one every ``checkpoint_every`` episodes per agent."""
    from agent_node.node import AgentNode
    from agent_node.replay import EpisodeReplay
    from swarm_proto.config import RunConfig
    from swarm_proto.net import NetConfig
    one_thread()
    learner, cfg, obs_dim, act_dim = one_learner(n, task, hidden, seed)
    with tempfile.TemporaryDirectory() as tmp:
        node = AgentNode(RunConfig(n_agents=n, task=task, out_dir=tmp), NetConfig(), cfg, 0)
        node.learner = learner
        node.replay = EpisodeReplay(cfg.buffer_size, EPISODE_LENGTH, n, obs_dim, act_dim)
        rng = np.random.default_rng(0)
        for _ in range(cfg.checkpoint_buffer_episodes):
            node.replay.add_episode(rng.standard_normal((EPISODE_LENGTH + 1, n, obs_dim)).astype(np.float32),
                                    rng.uniform(-1, 1, (EPISODE_LENGTH, n, act_dim)).astype(np.float32),
                                    np.zeros(EPISODE_LENGTH, np.float32), np.zeros(EPISODE_LENGTH, np.float32),
                                    np.zeros(EPISODE_LENGTH, bool))
        times = []
        for r in range(reps):
            t = now()
            node.save_checkpoint(r + 1)
            times.append(now() - t)
        size = Path(node.checkpoint_path()).stat().st_size
    return {"n": n, "checkpoint_s": med(times), "bytes": size, "every_episodes": cfg.checkpoint_every}


def bare_agent_rss(n: int, *, task: str, hidden: int, seed: int,
                   variants: tuple[str, ...] = ("learner", "no_torch_optim")) -> dict:
    """RSS of a process holding what an agent holds, without Zenoh (a subprocess, so nothing else of the
    benchmark is counted): torch imported; the real Learner and replay buffer after one act and one gradient
    step; and, as the lever, the same networks trained one step with a hand-written Adam (no torch.optim, whose
    first use imports torch._dynamo)."""
    import json
    import subprocess

    from bench.common import ROOT, child_env, python
    out = {}
    for variant in variants:
        res = subprocess.run([python(), "-m", "bench.inprocess", "--bare-rss", str(n), "--variant", variant,
                              "--task", task, "--hidden", str(hidden), "--seed", str(seed)], capture_output=True,
                             text=True, env=child_env(), cwd=str(ROOT), timeout=300)
        if res.returncode != 0:
            out[variant] = {"error": res.stderr[-500:]}
        else:
            out[variant] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def exit_cost(n: int, *, task: str, hidden: int, seed: int, reps: int = 3) -> dict:
    """How long a process holding an agent's Learner (torch, torch.optim and so torch._dynamo imported) takes to
    end after its last line: normal interpreter finalization (what an agent does) vs ``os._exit``."""
    import json
    import subprocess

    from bench.common import ROOT, child_env, python
    out = {}
    for mode in ("normal", "os_exit"):
        times = []
        for _ in range(reps):
            res = subprocess.run([python(), "-m", "bench.inprocess", "--bare-rss", str(n), "--task", task, "--hidden",
                                  str(hidden), "--seed", str(seed), "--exit", mode], capture_output=True, text=True,
                                 env=child_env(), cwd=str(ROOT), timeout=300)
            end = time.monotonic()
            if res.returncode == 0:
                times.append(end - json.loads(res.stdout.strip().splitlines()[-1])["end_monotonic"])
        out[f"{mode}_s"] = med(times)
    return out


def _bare_main(n: int, variant: str, task: str, hidden: int, seed: int, exit_mode: str = "normal") -> None:
    import json
    import os
    import sys

    from bench.common import proc_mem
    t0 = time.perf_counter()
    marks = {"python_mb": proc_mem(os.getpid())["VmRSS"]}
    import torch
    one_thread()
    marks["torch_imported_mb"] = proc_mem(os.getpid())["VmRSS"]
    from agent_node.replay import EpisodeReplay
    from bench.bench_critic import random_batch
    obs_dim, act_dim = task_dims(task, n)
    cfg = learner_config(task, hidden)
    batch = random_batch(np.random.default_rng(0), cfg.batch_size, n, obs_dim, act_dim)
    if variant == "learner":
        lr, cfg, obs_dim, act_dim = one_learner(n, task, hidden, seed)
        lr.act(np.zeros(obs_dim, np.float32))
        lr.update(batch)
        held = [lr]
    else:
        import copy

        from agent_node.networks import GaussianActor, MLPCritic
        actor = GaussianActor(obs_dim, act_dim, hidden)
        critics = [MLPCritic(n, obs_dim, act_dim, hidden) for _ in range(3)]
        held = [copy.deepcopy(c) for c in critics]      # target critics, held as the Learner holds them
        params = [p for m in (actor, *critics) for p in m.parameters()]
        moments = [(torch.zeros_like(p), torch.zeros_like(p)) for p in params]
        obs = torch.as_tensor(batch["obs"])
        a, logp = actor.sample(obs)
        loss = sum(c(obs, a).mean() for c in critics) + logp.mean()
        loss.backward()
        with torch.no_grad():   # one Adam step by hand
            for p, (m, v) in zip(params, moments):
                m.mul_(0.9).add_(p.grad, alpha=0.1)
                v.mul_(0.999).addcmul_(p.grad, p.grad, value=0.001)
                p.sub_(1e-3 * (m / 0.1) / ((v / 0.001).sqrt() + 1e-8))
    rb = EpisodeReplay(cfg.buffer_size, EPISODE_LENGTH, n, obs_dim, act_dim)
    marks["agent_state_mb"] = proc_mem(os.getpid())["VmRSS"]
    marks["objects_held"] = len(held)
    marks["torch_dynamo_imported"] = "torch._dynamo" in sys.modules
    marks["replay_nbytes_mb"] = rb.nbytes() / 2**20
    marks["seconds"] = time.perf_counter() - t0
    marks["end_monotonic"] = time.monotonic()
    print(json.dumps(marks), flush=True)
    if exit_mode == "os_exit":
        os._exit(0)


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--bare-rss", type=int, required=True)
    ap.add_argument("--variant", default="learner", choices=("learner", "no_torch_optim"))
    ap.add_argument("--task", default="formation")
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--exit", default="normal", choices=("normal", "os_exit"))
    a = ap.parse_args()
    _bare_main(a.bare_rss, a.variant, a.task, a.hidden, a.seed, a.exit)
