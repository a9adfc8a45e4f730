"""Micro-measurements of the system's pieces, each in one process on one thread: actor inference, a gradient
step with either critic, the arithmetic and codec of a consensus round, the message codec, the replay memory,
a checkpoint, the RSS of a bare agent and the cost of a process's exit."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from launch import spawn
from launch.common import med, one_thread
from launch.inprocess import EPISODE_LENGTH, learner_config, one_learner, task_dims

now = time.perf_counter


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
    """AgentNode.save_checkpoint as a run writes it: every ``checkpoint_every`` episodes per agent, the learner,
    optimizers and RNG with the episodes played since the last one appended to the buffer's segment files
    (``checkpoint_s``), and once at the end the learner with the last 200 buffer episodes inside the checkpoint
    (``final_checkpoint_s``); fsync included."""
    from agent_node import checkpoint
    from agent_node.node import AgentNode
    from agent_node.replay import EpisodeReplay
    from swarm_proto.config import RunConfig
    from swarm_proto.net import NetConfig
    one_thread()
    learner, cfg, obs_dim, act_dim = one_learner(n, task, hidden, seed)
    rng = np.random.default_rng(0)

    def play(episodes: int) -> None:
        for _ in range(episodes):
            node.replay.add_episode(rng.standard_normal((EPISODE_LENGTH + 1, n, obs_dim)).astype(np.float32),
                                    rng.uniform(-1, 1, (EPISODE_LENGTH, n, act_dim)).astype(np.float32),
                                    np.zeros(EPISODE_LENGTH, np.float32), np.zeros(EPISODE_LENGTH, np.float32),
                                    np.zeros(EPISODE_LENGTH, bool))

    with tempfile.TemporaryDirectory() as tmp:
        node = AgentNode(RunConfig(n_agents=n, task=task, out_dir=tmp), NetConfig(), cfg, 0)
        node.learner = learner
        node.replay = EpisodeReplay(cfg.buffer_size, EPISODE_LENGTH, n, obs_dim, act_dim)
        node.segments = checkpoint.ReplaySegments(node.checkpoint_path().with_suffix(".replay"))   # as build() does
        play(cfg.checkpoint_buffer_episodes)
        node.save_checkpoint(1)                   # the segments now hold what came before
        every = max(cfg.checkpoint_every, 1)
        times, final = [], []
        for r in range(reps):
            play(every)
            t = now()
            node.save_checkpoint(r + 2)
            times.append(now() - t)
        size = Path(node.checkpoint_path()).stat().st_size
        for r in range(reps):
            t = now()
            node.save_checkpoint(reps + 2, finished=True)
            final.append(now() - t)
        final_size = Path(node.checkpoint_path()).stat().st_size
    return {"n": n, "checkpoint_s": med(times), "bytes": size, "every_episodes": cfg.checkpoint_every,
            "final_checkpoint_s": med(final), "final_bytes": final_size}


def bare_agent_rss(n: int, *, task: str, hidden: int, seed: int,
                   variants: tuple[str, ...] = ("learner", "no_torch_optim")) -> dict:
    """RSS of a process holding what an agent holds, without Zenoh (a subprocess, so nothing else of the
    benchmark is counted): torch imported; the real Learner and replay buffer after one act and one gradient
    step; and, as the lever, the same networks trained one step with a hand-written Adam (no torch.optim, whose
    first use imports torch._dynamo)."""
    import json

    from bench.common import ROOT, child_env
    out = {}
    for variant in variants:
        res = spawn.run(spawn.module_command("bench.micro", "--bare-rss", str(n), "--variant", variant, "--task", task,
                                             "--hidden", str(hidden), "--seed", str(seed)),
                        env=child_env(), cwd=ROOT, timeout=300)
        if res.returncode != 0:
            out[variant] = {"error": res.stderr[-500:]}
        else:
            out[variant] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def exit_cost(n: int, *, task: str, hidden: int, seed: int, reps: int = 3) -> dict:
    """How long a process holding an agent's Learner (torch, torch.optim and so torch._dynamo imported) takes to
    end after its last line: normal interpreter finalization (what an agent does) vs ``os._exit``."""
    import json

    from bench.common import ROOT, child_env
    out = {}
    for mode in ("normal", "os_exit"):
        times = []
        for _ in range(reps):
            res = spawn.run(spawn.module_command("bench.micro", "--bare-rss", str(n), "--task", task, "--hidden",
                                                 str(hidden), "--seed", str(seed), "--exit", mode),
                            env=child_env(), cwd=ROOT, timeout=300)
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
