"""The benchmark suite: how fast and how lean the swarm is, each figure beside its reference, measured in the
same run, as ratios.

    python -m bench                 # full: N = 3, 10, 20 (waits for a quiet machine first)
    python -m bench --quick         # N = 3 only, few repetitions (< 2 minutes)
    python -m bench --agents 3 10   # choose the swarm sizes
    python -m bench --secure-cost   # only the secure mode's cost: plain and --secure runs, N = 3 and 10

Writes ``--out`` (default ``bench/results/bench.json``) and prints the table. Sections, per N:

1. step loop: env steps/s of a real ``launch/run_swarm.py`` run before training starts (play_s in
   metrics.csv) vs one process stepping the same env with the same actors; per-step critical-path split
   from ``bench.probe`` timestamps;
2. consensus round: ``AgentNode.consensus_round`` among N real nodes vs the same bytes over raw TCP and the
   same tensors over gloo, on the same graphs (``bench.rounds``);
3. training iteration: the run's episode_s vs the N learners one after another in one process vs the
   compute floor;
4. memory: agents' RSS from /proc while the run is going; replay bytes vs the lower bound;
5. scaling: the above against N at density 0.4;
then the issue's targets with PASS/MISS and the 20,000-episode N = 10 extrapolation.
"""
from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path

from bench import common
from bench.common import loadavg, ratio
from launch import common as launch_common
from launch.common import cores, machine

TARGETS = {   # issue 16
    "iteration_vs_single_process": 1.0,      # N = 3 and 10 (moonshot 0.7 at N = 10: the swarm has two cores)
    "iteration_vs_floor_n10": 1.8,
    "cpu_per_agent_step_us": 200.0,          # learning off, from /proc, per agent per step
    "step_loop_ms_n10": 2.0,
    "round_vs_tcp": 2.0,                     # the default transport on one host
    "round_vs_gloo": 2.5,
    "round_tcp_only_vs_tcp": 3.0,            # shared memory off: the multi-host case
    "gnn_vs_mlp_step_n10": 1.5,
    "replay_vs_lower_bound": 1.1,
    "idle_agent_rss_mb": 400.0,
    "hours_20k_episodes_n10": 1.0,
}
PAPER_EPISODES = 20_000


class Bench:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.work = Path(args.work)
        self.work.mkdir(parents=True, exist_ok=True)
        self.result: dict = {"per_n": {}, "errors": [], "skipped": [], "loads": []}
        self.t0 = time.monotonic()
        self.gate_spent = 0.0

    def log(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f} s, load {loadavg()[:1]}] {text}", flush=True)

    def section(self, name: str, fn, *a, gate: bool = True, **kw):
        """Run one measurement; an error is recorded and the suite goes on. With ``--gate-cores``, a section
        waits first until other processes use at most that many cores (they share this machine)."""
        gate_info = None
        left = self.args.gate_total_s - self.gate_spent
        if gate and self.args.gate_cores > 0 and left > 0:
            gate_info = common.wait_idle(self.args.gate_cores, min(self.args.gate_max_s, left))
            self.gate_spent += gate_info["waited_s"]
            if gate_info["waited_s"] > 3.5:
                self.log(f"waited {gate_info['waited_s']:.0f} s for other processes to use <= "
                         f"{self.args.gate_cores} cores (now {gate_info['busy_cores']})")
        load0 = loadavg()
        snap = common.cpu_snapshot()
        t = time.monotonic()
        self.log(f"{name} ...")
        try:
            out = fn(*a, **kw)
        except Exception as exc:  # noqa: BLE001 - one failed section must not lose the others
            self.result["errors"].append({"section": name, "error": repr(exc), "trace": traceback.format_exc()[-3000:]})
            self.log(f"{name} FAILED: {exc!r}")
            out = None
        self.result["loads"].append({"section": name, "load_before": load0, "load_after": loadavg(),
                                     "foreign_cores": round(common.foreign_cores(snap, common.cpu_snapshot()), 2),
                                     "gate": gate_info, "seconds": round(time.monotonic() - t, 1)})
        return out

    # --- per N ---------------------------------------------------------------------------------------------
    def measure_n(self, n: int) -> dict:
        from bench import micro, rounds, swarm_runs
        from launch import inprocess
        a = self.args
        quick = a.quick
        res: dict = {"n": n}
        res["inprocess"] = self.section(f"N={n} in-process iteration (N learners, one thread)",
                                        inprocess.training_iteration, n, task=a.task, hidden=a.hidden, seed=a.seed,
                                        iterations=a.iterations or (6 if quick else (20 if n <= 10 else 8)))
        res["round_compute"] = self.section(f"N={n} round arithmetic and codec", micro.round_compute, n,
                                            task=a.task, hidden=a.hidden, seed=a.seed, gate=False)
        res["replay"] = self.section(f"N={n} replay memory", micro.replay_memory, n, task=a.task, hidden=a.hidden,
                                     gate=False)
        res["bare_rss"] = self.section(f"N={n} RSS of a bare agent (no Zenoh)", micro.bare_agent_rss, n,
                                       task=a.task, hidden=a.hidden, seed=a.seed,
                                       variants=("learner",) if quick else ("learner", "no_torch_optim"), gate=False)
        vec = self.work / f"vectors_n{n}.npz"
        sizes = self.section(f"N={n} consensus payloads", rounds.consensus_payloads, n, a.task, a.hidden, a.seed, vec,
                             gate=False)
        res["payload"] = sizes
        res["rounds"] = {}
        if sizes:
            for method in rounds.METHODS:
                res["rounds"][method] = self.section(
                    f"N={n} consensus round over {method}", rounds.run_method, method, n,
                    rounds=a.rounds or (8 if quick else 20), task=a.task, hidden=a.hidden, seed=a.seed,
                    density=a.density, workdir=self.work / "rounds", vectors=vec, sizes=sizes)
            # both ways on one host: "zenoh" is the default (parameters through shared memory); this is TCP alone,
            # what a round between hosts does
            res["rounds"]["zenoh_tcp"] = self.section(
                f"N={n} consensus round over zenoh, shared memory off", rounds.run_method, "zenoh", n,
                rounds=a.rounds or (8 if quick else 20), task=a.task, hidden=a.hidden, seed=a.seed,
                density=a.density, workdir=self.work / "rounds", vectors=vec, sizes=sizes, levers="shm_off")
        first_train = inprocess.first_training_episode(inprocess.learner_config(a.task, a.hidden).batch_size)
        train_eps = a.train_episodes or (8 if quick else (30 if n <= 10 else 15))
        res["swarm"] = self.section(f"N={n} distributed run ({first_train} + {train_eps} episodes)", swarm_runs.run,
                                    n, task=a.task, episodes=first_train + train_eps, first_train=first_train,
                                    out=self.work / f"swarm_n{n}", seed=a.seed, log=self.log,
                                    extra=["--density", str(a.density)])
        # the reference again, right after the swarm: these machines drift by up to 2x within an hour, so the
        # iteration ratio is taken against the mean of the reference before and after the run it is compared with
        res["inprocess_after"] = self.section(
            f"N={n} in-process iteration again, after the distributed run (drift bracket)",
            inprocess.training_iteration, n, task=a.task, hidden=a.hidden, seed=a.seed,
            iterations=a.iterations or (6 if quick else (10 if n <= 10 else 4)))
        before, after = (_g(res, k, "iteration_s", "median") for k in ("inprocess", "inprocess_after"))
        if before == before and after == after:   # (not NaN)
            self.log(f"N={n} reference iteration {before * 1e3:.1f} ms before the run, {after * 1e3:.1f} ms after "
                     f"({after / before:.2f}x)")
        return res

    def measure_levers(self) -> dict:
        """The fixes the profile points at, applied to the unchanged system through ``bench.probe`` (import-time
        wrappers), measured against the baseline run of the same N in this benchmark."""
        from bench import rounds, swarm_runs
        from launch import inprocess
        a = self.args
        out: dict = {}
        first_train = inprocess.first_training_episode(inprocess.learner_config(a.task, a.hidden).batch_size)
        for n in a.levers_n:
            res: dict = {"runs": {}, "rounds": {}}
            res["baselines"] = {}
            for levers in a.lever_sets:
                names = levers.split(",")
                flags = ["--shared-memory", "false"] if "shm_off" in names else []
                # each lever run right after its own baseline run, so that a change in machine load between
                # the two is as small as it can be
                res["baselines"][levers] = self.section(
                    f"N={n} distributed run, baseline paired with {levers}", swarm_runs.run, n, task=a.task,
                    episodes=first_train + a.lever_train_episodes, first_train=first_train,
                    out=self.work / f"swarm_n{n}_base_{levers.replace(',', '_')}", seed=a.seed, log=self.log,
                    extra=["--density", str(a.density)])
                res["runs"][levers] = self.section(
                    f"N={n} distributed run with levers {levers}", swarm_runs.run, n, task=a.task,
                    episodes=first_train + a.lever_train_episodes, first_train=first_train,
                    out=self.work / f"swarm_n{n}_{levers.replace(',', '_')}",
                    seed=a.seed, levers=",".join(x for x in names if x != "shm_off"), log=self.log,
                    extra=["--density", str(a.density), *flags])
            vec = self.work / f"vectors_n{n}.npz"
            sizes = (self.result["per_n"].get(str(n)) or {}).get("payload")
            if sizes and vec.exists():
                for levers in a.round_lever_sets:
                    res["rounds"][levers] = self.section(
                        f"N={n} consensus round over zenoh with levers {levers}", rounds.run_method, "zenoh", n,
                        rounds=a.rounds or 20, task=a.task, hidden=a.hidden, seed=a.seed, density=a.density,
                        workdir=self.work / "rounds", vectors=vec, sizes=sizes, levers=levers)
            out[str(n)] = res
            self.save()
        return out

    def measure_monitor(self) -> dict:
        """The N = 10 (``--agents``) iteration with the live monitor on against off, in turns (bench/monitor_pair.py)."""
        from bench import monitor_pair
        from launch import inprocess
        a = self.args
        first_train = inprocess.first_training_episode(inprocess.learner_config(a.task, a.hidden).batch_size)
        out = {}
        for n in a.agents:
            res = monitor_pair.measure(self, n, a.monitor_pairs, first_train + (a.train_episodes or 20), first_train)
            self.log(f"N={n} monitor on / off: iteration {res['ratio_on_vs_off']:.3f}x (pairs {res['pair_ratios']}; "
                     f"the off runs differ by up to {res['noise_off_max_vs_min']:.3f}x among themselves)")
            out[str(n)] = res
            self.save()
        return out

    def run(self) -> dict:
        from bench import micro, profile, swarm_runs
        from launch import inprocess
        a = self.args
        r = self.result
        r["meta"] = {"machine": machine(), "argv": sys.argv[1:], "quick": a.quick, "agents": a.agents,
                     "started": time.strftime("%Y-%m-%d %H:%M:%S"), "load_at_start": loadavg()}
        if a.max_load > 0:
            r["meta"]["quiet_wait"] = common.wait_quiet(a.max_load, poll_s=30, max_wait_s=a.max_wait, log=self.log)
        r["meta"]["load_at_launch"] = r["meta"]["load_at_start"]
        r["meta"]["load_at_start"] = loadavg()   # when the measurements begin
        r["config"] = {"task": a.task, "hidden": a.hidden, "density": a.density, "seed": a.seed,
                       "episode_length": inprocess.EPISODE_LENGTH,
                       "batch": inprocess.learner_config(a.task, a.hidden).batch_size, "threads": 1,
                       "cores": cores()}
        launch_common.one_thread()
        if a.monitor_pairs:
            r["monitor"] = self.measure_monitor()
            self.save()
            if a.monitor_only:
                return r
        r["micro"] = {
            "actor_inference": self.section("actor inference torch vs numpy", micro.actor_inference, a.task,
                                            a.hidden, a.seed),
            "checkpoint": self.section("checkpoint cost (N=10)", micro.checkpoint_cost, 10, task=a.task,
                                       hidden=a.hidden, seed=a.seed, gate=False),
            "exit": self.section("agent-like process exit: interpreter finalization vs os._exit",
                                 micro.exit_cost, 10, task=a.task, hidden=a.hidden, seed=a.seed,
                                 reps=1 if a.quick else 3, gate=False),
        }
        crit_ns = [3, 10] if a.quick else sorted({3, 10, *[n for n in a.agents if n <= 20]})
        r["critic"] = {str(n): self.section(f"N={n} GNN vs MLP gradient step", micro.critic_step_ratio, n,
                                            task=a.task, hidden=a.hidden, seed=a.seed,
                                            repeats=6 if a.quick else 15) for n in crit_ns}
        for n in a.agents:
            r["per_n"][str(n)] = self.measure_n(n)
            self.save()   # partial results survive an interruption
        if a.levers and not a.quick:
            r["levers"] = self.measure_levers()
        if a.profile and not a.quick and profile.available():
            n = a.profile_n
            first_train = inprocess.first_training_episode(r["config"]["batch"])
            done = r["per_n"].get(str(n), {}).get("swarm") or {}
            it = (done.get("iteration_s") or {}).get("median", 0.6)
            ep_off = (done.get("iteration_s_learning_off") or {}).get("median", 0.4)
            dur = max(6.0, min(12.0, 20 * it))
            r["profile"] = {
                # the step loop: a run that never trains (the buffer never reaches the batch size)
                "learning_off": self.section(
                    f"N={n} profiled run, learning off (py-spy, 8 s)", swarm_runs.run, n, task=a.task,
                    episodes=4 + int(8 / max(ep_off, 0.05)) + 6, first_train=10**6, out=self.work / f"swarm_n{n}_prof_off",
                    seed=a.seed, profile_s=8, profile_from=2, log=self.log,
                    extra=["--density", str(a.density), "--batch-size", "500000"]),
                "training": self.section(
                    f"N={n} profiled run, training (py-spy, {dur:.0f} s)", swarm_runs.run, n, task=a.task,
                    episodes=first_train + 4 + int(dur / max(it, 0.05)) + 6, first_train=first_train,
                    out=self.work / f"swarm_n{n}_prof_train", seed=a.seed, profile_s=dur, log=self.log,
                    extra=["--density", str(a.density)]),
            }
        elif a.profile and not a.quick:
            r["skipped"].append("py-spy profile: py-spy is not installed (pip install py-spy)")
        if a.quick:
            r["skipped"].append("quick: N=10/20 not run, so targets at N=10 and the 20,000-episode extrapolation "
                                "are not measured; no py-spy profile")
        for n in (20, 50):
            if n not in a.agents and not a.quick:
                r["skipped"].append(f"N={n}: not run ({'time: ~20 processes already take ~4 minutes per section' if n == 20 else 'time and memory: 52 processes on 2 cores, ~25 GB RSS (~13 GB PSS) on this 23.5 GB machine'})")
        r["meta"]["load_at_end"] = loadavg()
        r["meta"]["duration_s"] = round(time.monotonic() - self.t0, 1)
        r["figures"] = figures(r)
        r["lever_figures"] = lever_figures(r)
        r["targets"] = targets(r)
        r["extrapolation"] = extrapolate(r)
        r["table"] = table_rows(r)
        self.save()
        return r

    def save(self) -> None:
        launch_common.write_json(Path(self.args.out), self.result)

    # --- the secure mode's cost (--secure-cost) -----------------------------------------------------------
    def run_secure_cost(self) -> dict:
        """Only the secure mode's cost: for each N a plain run and a ``run_swarm --secure`` run (TLS, mTLS, the
        run's ACL and the launcher counting refusals) of the same seed and length, back to back so that the
        machine's load changes as little as it can between them, and the secure/plain ratio of the time per
        step (learning off, and training) and per consensus round."""
        from bench import swarm_runs
        from launch import inprocess
        a = self.args
        r = self.result
        r["meta"] = {"machine": machine(), "argv": sys.argv[1:], "agents": a.agents,
                     "started": time.strftime("%Y-%m-%d %H:%M:%S"), "load_at_start": loadavg()}
        if a.max_load > 0:
            r["meta"]["quiet_wait"] = common.wait_quiet(a.max_load, poll_s=30, max_wait_s=a.max_wait, log=self.log)
        launch_common.one_thread()
        first_train = inprocess.first_training_episode(inprocess.learner_config(a.task, a.hidden).batch_size)
        episodes = first_train + (a.train_episodes or 15)
        r["secure"] = {}
        for n in a.agents:
            res: dict = {}
            for mode, flags in (("plain", []), ("secure", ["--secure"])):
                res[mode] = self.section(f"N={n} distributed run, {mode}", swarm_runs.run, n, task=a.task,
                                         episodes=episodes, first_train=first_train,
                                         out=self.work / f"secure_n{n}_{mode}", seed=a.seed, log=self.log,
                                         extra=["--density", str(a.density), *flags])
            res["secure_over_plain"] = {
                "play_step_s_learning_off": ratio(_g(res, "secure", "play_step_s_learning_off"),
                                                  _g(res, "plain", "play_step_s_learning_off")),
                "play_step_s_training": ratio(_g(res, "secure", "play_step_s_training"),
                                              _g(res, "plain", "play_step_s_training")),
                "agent_round_s": ratio(_g(res, "secure", "agent_round_s", "median"),
                                       _g(res, "plain", "agent_round_s", "median")),
                "iteration_s": ratio(_g(res, "secure", "iteration_s", "median"),
                                     _g(res, "plain", "iteration_s", "median")),
            }
            self.log(f"N={n} secure/plain: " + ", ".join(f"{k} {v:.2f}x" for k, v in res["secure_over_plain"].items()))
            r["secure"][str(n)] = res
            self.save()
        return r


# --- figures -----------------------------------------------------------------------------------------------
def _g(d, *path, default=float("nan")):
    for p in path:
        if not isinstance(d, dict) or p not in d or d[p] is None:
            return default
        d = d[p]
    return d


def figures(r: dict) -> dict:
    """Every figure per N, next to its reference, as ratios."""
    out = {}
    ncores = r["config"]["cores"]
    act1 = _g(r, "micro", "actor_inference", "torch_warm_s")
    for key, d in r["per_n"].items():
        n = int(key)
        ip, sw = d.get("inprocess") or {}, d.get("swarm") or {}
        rd = d.get("rounds") or {}
        f: dict = {}
        # 1. step loop
        dist_step = _g(sw, "play_step_s_learning_off")
        in_step = _g(ip, "step_loop", "step_s")
        env_step = _g(ip, "step_loop", "env_per_step_s")
        cpu_off = sw.get("cpu_learning_off") or {}
        f["step"] = {"distributed_step_s": dist_step, "distributed_steps_per_s": ratio(1, dist_step),
                     # CPU per agent per step while learning is off, from /proc: everything an agent process did
                     # over those episodes (its round and ready report included), and the play phase alone
                     "cpu_per_agent_step_s": ratio(_g(cpu_off, "cpu_per_episode_s_agent_mean"),
                                                   _g(sw, "steps_per_episode")),
                     "cpu_per_env_step_s": ratio(_g(cpu_off, "cpu_per_episode_s_env"), _g(sw, "steps_per_episode")),
                     "cpu_play_per_agent_step_s": _g(sw, "agent_cpu_play_per_step_s_learning_off"),
                     "inprocess_step_s": in_step, "inprocess_steps_per_s": ratio(1, in_step),
                     "ratio_vs_inprocess": ratio(dist_step, in_step),
                     "env_step_s": env_step, "one_act_s": act1, "ratio_vs_env_step_plus_one_act":
                     ratio(dist_step, env_step + act1),
                     "split": sw.get("step_split")}
        # 2. round
        z, t, g, tm = (_g(rd, m, "round_wall_s", "median") for m in ("zenoh", "tcp", "gloo", "tcp_mix"))
        zt = _g(rd, "zenoh_tcp", "round_wall_s", "median")
        f["round"] = {"zenoh_s": z, "tcp_s": t, "gloo_s": g, "ratio_vs_tcp": ratio(z, t), "ratio_vs_gloo": ratio(z, g),
                      "zenoh_tcp_only_s": zt, "tcp_only_ratio_vs_tcp": ratio(zt, t),
                      "tcp_only_ratio_vs_gloo": ratio(zt, g), "shm_vs_tcp_only": ratio(z, zt),
                      "tcp_mix_s": tm, "ratio_vs_tcp_mix": ratio(z, tm),
                      "gloo_vs_tcp": ratio(g, t), "phases_s": _g(rd, "zenoh", "phases_median_s", default={}),
                      "in_run_round_s_training": _g(sw, "agent_round_s", "median"),
                      "in_run_round_s_learning_off": _g(sw, "agent_round_s_learning_off", "median"),
                      "payload_bytes": _g(rd, "zenoh", "payload_bytes"),
                      "bytes_per_round": _g(rd, "zenoh", "bytes_per_round"),
                      "links_per_round": _g(rd, "zenoh", "links_per_round"),
                      "raw_bytes_per_round": 2 * _g(rd, "zenoh", "links_per_round") * 4 * _g(d, "payload", "floats_total"),
                      "cpu_per_agent_round_s": _g(d, "round_compute", "round_cpu_s")}
        # 3. iteration
        dist_it = _g(sw, "iteration_s", "median")
        in_before = _g(ip, "iteration_s", "median")
        in_after = _g(d.get("inprocess_after") or {}, "iteration_s", "median")
        in_it = (in_before + in_after) / 2 if in_after == in_after else in_before   # the drift bracket's mean
        grads = _g(ip, "gradient_steps_sum_s")
        floor_parts = {"gradient_steps_over_cores_s": grads / ncores,
                       "serial_env_steps_s": env_step * r["config"]["episode_length"],
                       "round_at_tcp_speed_s": t}
        floor = sum(floor_parts.values())
        f["iteration"] = {"distributed_s": dist_it, "single_process_s": in_it, "single_process_before_s": in_before,
                          "single_process_after_s": in_after, "reference_drift": ratio(in_after, in_before),
                          "floor_s": floor,
                          "floor_parts_s": floor_parts, "ratio_vs_single_process": ratio(dist_it, in_it),
                          "ratio_vs_floor": ratio(dist_it, floor), "single_process_vs_floor": ratio(in_it, floor),
                          "gradient_steps_sum_s": grads, "distributed_parts_s": {
                              "play": _g(sw, "play_s_training", "median"),
                              "train (agent median)": _g(sw, "agent_train_s", "median"),
                              "round (agent median)": _g(sw, "agent_round_s", "median")},
                          "single_process_parts_s": {k: _g(ip, f"{k}_s", "median") for k in ("play", "train", "consensus")},
                          "cpu": sw.get("cpu")}
        # 4. memory
        mem = sw.get("memory") or {}
        rb = d.get("replay") or {}
        bare = d.get("bare_rss") or {}
        f["memory"] = {"idle_rss_mb_median": _g(mem, "idle_rss_mb", "median"),
                       "idle_rss_mb_max": _g(mem, "idle_rss_mb", "max"),
                       "training_rss_mb_median": _g(mem, "training_rss_mb", "median"),
                       "peak_rss_mb_max": _g(mem, "peak_rss_mb", "max"),
                       "idle_pss_mb_median": _g(mem, "idle_pss_mb", "median"),
                       "bare_agent_rss_mb": _g(bare, "learner", "agent_state_mb"),
                       "bare_agent_without_torch_optim_rss_mb": _g(bare, "no_torch_optim", "agent_state_mb"),
                       "torch_import_rss_mb": _g(bare, "learner", "torch_imported_mb"),
                       "ratio_idle_vs_bare": ratio(_g(mem, "idle_rss_mb", "median"),
                                                   _g(bare, "learner", "agent_state_mb")),
                       "replay_nbytes": _g(rb, "nbytes"), "replay_lower_bound": _g(rb, "lower_bound_bytes"),
                       "replay_ratio": _g(rb, "ratio_to_lower_bound"),
                       "replay_obs_twice_ratio": _g(rb, "ratio_obs_twice_to_lower_bound"),
                       "rss_at_full_buffer_mb": _g(mem, "training_rss_mb", "median") + _g(rb, "nbytes") / 2**20,
                       "env_server_rss_mb": _g(mem, "env_server_rss_mb"), "total_rss_mb": _g(mem, "total_rss_mb"),
                       "total_pss_mb": _g(mem, "total_pss_mb")}
        f["scaling"] = {"n": n, "distributed_iteration_s": dist_it, "single_process_iteration_s": in_it,
                        "zenoh_round_s": z, "bytes_per_round": f["round"]["bytes_per_round"],
                        "links_per_round": f["round"]["links_per_round"], "startup_s": _g(sw, "startup_s")}
        out[key] = f
    return out


def lever_figures(r: dict) -> dict:
    """Each lever run against the baseline of the same N: step, iteration, in-run round, harness round."""
    out = {}
    for key, lv in (r.get("levers") or {}).items():
        base = r["per_n"].get(key) or {}
        bsw = base.get("swarm") or {}
        fig = r["figures"].get(key) or {}
        rows = {}
        for levers, sw in (lv.get("runs") or {}).items():
            if not sw:
                continue
            bsw = (lv.get("baselines") or {}).get(levers) or bsw
            step = _g(sw, "play_step_s_learning_off")
            it = _g(sw, "iteration_s", "median")
            rows[levers] = {
                "baseline_step_s": _g(bsw, "play_step_s_learning_off"),
                "baseline_iteration_s": _g(bsw, "iteration_s", "median"),
                "baseline_in_run_round_s": _g(bsw, "agent_round_s", "median"),
                "baseline_idle_rss_mb_max": _g(bsw, "memory", "idle_rss_mb", "max"),
                "baseline_cpu_per_step_s_learning_off": ratio(_g(bsw, "cpu_learning_off", "cpu_per_episode_s_total"),
                                                              _g(bsw, "steps_per_episode")),
                "step_s": step, "step_vs_baseline": ratio(step, _g(bsw, "play_step_s_learning_off")),
                "step_vs_env_step_plus_one_act": ratio(step, _g(fig, "step", "env_step_s") + _g(fig, "step", "one_act_s")),
                "iteration_s": it, "iteration_vs_baseline": ratio(it, _g(bsw, "iteration_s", "median")),
                "iteration_vs_single_process": ratio(it, _g(fig, "iteration", "single_process_s")),
                "iteration_vs_floor": ratio(it, _g(fig, "iteration", "floor_s")),
                "in_run_round_s": _g(sw, "agent_round_s", "median"),
                "in_run_round_vs_baseline": ratio(_g(sw, "agent_round_s", "median"), _g(bsw, "agent_round_s", "median")),
                "cpu_per_step_s_learning_off": ratio(_g(sw, "cpu_learning_off", "cpu_per_episode_s_total"),
                                                     _g(sw, "steps_per_episode")),
                "split": _g(sw, "step_split", "critical_path_mean_s", default={}),
                "idle_rss_mb_max": _g(sw, "memory", "idle_rss_mb", "max")}
        rounds_ = {}
        for levers, rd in (lv.get("rounds") or {}).items():
            if rd:
                z = _g(rd, "round_wall_s", "median")
                rounds_[levers] = {"round_s": z, "vs_baseline": ratio(z, _g(fig, "round", "zenoh_s")),
                                   "vs_tcp": ratio(z, _g(fig, "round", "tcp_s")),
                                   "vs_gloo": ratio(z, _g(fig, "round", "gloo_s")),
                                   "phases_s": rd.get("phases_median_s")}
        bases = [b for b in (lv.get("baselines") or {}).values() if b] + ([base.get("swarm")] if base.get("swarm") else [])
        spread = {"runs": len(bases),
                  "step_s": [_g(b, "play_step_s_learning_off") for b in bases],
                  "iteration_s": [_g(b, "iteration_s", "median") for b in bases]}
        out[key] = {"runs": rows, "rounds": rounds_, "baseline_repeats": spread}
    return out


def targets(r: dict) -> list[dict]:
    fig = r["figures"]
    rows = []

    def add(name, n, value, limit, what, unit="x"):
        ok = value == value and value <= limit
        rows.append({"target": name, "n": n, "value": value, "limit": limit, "unit": unit, "what": what,
                     "verdict": ("PASS" if ok else "MISS") if value == value else "NOT MEASURED",
                     "over_by": (value / limit) if value == value and limit else float("nan")})
    for key, f in fig.items():
        n = int(key)
        if n in (3, 10):
            add("iteration_vs_single_process", n, f["iteration"]["ratio_vs_single_process"],
                TARGETS["iteration_vs_single_process"], "distributed iteration / same N learners in one process")
        if n == 10:
            add("iteration_vs_floor_n10", n, f["iteration"]["ratio_vs_floor"], TARGETS["iteration_vs_floor_n10"],
                "distributed iteration / compute floor")
            add("step_loop_ms_n10", n, 1e3 * f["step"]["distributed_step_s"], TARGETS["step_loop_ms_n10"],
                "step loop, learning off (ms per step)", unit="ms")
        add("cpu_per_agent_step_us", n, 1e6 * f["step"]["cpu_per_agent_step_s"], TARGETS["cpu_per_agent_step_us"],
            "CPU per agent per step, learning off, /proc (µs; round and ready report included)", unit="µs")
        add("round_vs_tcp", n, f["round"]["ratio_vs_tcp"], TARGETS["round_vs_tcp"],
            "Zenoh consensus round (default: shared memory on one host) / raw TCP, same graph and bytes")
        add("round_vs_gloo", n, f["round"]["ratio_vs_gloo"], TARGETS["round_vs_gloo"],
            "Zenoh consensus round (default: shared memory on one host) / gloo point-to-point, same tensors")
        add("round_tcp_only_vs_tcp", n, f["round"]["tcp_only_ratio_vs_tcp"], TARGETS["round_tcp_only_vs_tcp"],
            "Zenoh consensus round, shared memory off (the multi-host case) / raw TCP")
        add("replay_vs_lower_bound", n, f["memory"]["replay_ratio"], TARGETS["replay_vs_lower_bound"],
            "EpisodeReplay.nbytes / lower bound (each observation once)")
        add("idle_agent_rss_mb", n, f["memory"]["idle_rss_mb_max"], TARGETS["idle_agent_rss_mb"],
            "largest idle agent RSS (MB)", unit="MB")
    crit = _g(r, "critic", "10", "ratio_paired_median")
    add("gnn_vs_mlp_step_n10", 10, crit, TARGETS["gnn_vs_mlp_step_n10"], "GNN critic gradient step / MLP critic's")
    ex = extrapolate(r)
    add("hours_20k_episodes_n10", 10, _g(ex, "distributed_hours"), TARGETS["hours_20k_episodes_n10"],
        "20,000 episodes at N=10, extrapolated (h)", unit="h")
    return rows


def extrapolate(r: dict) -> dict:
    f = r["figures"].get("10")
    if not f:
        return {"available": False, "why": "N=10 not measured"}
    it = f["iteration"]
    ck = _g(r, "micro", "checkpoint")
    every = _g(ck, "every_episodes", default=50)
    ckpt_total = PAPER_EPISODES / every * 10 * _g(ck, "checkpoint_s", default=0.0) / r["config"]["cores"]
    startup = _g(f, "scaling", "startup_s", default=0.0)
    dist = PAPER_EPISODES * it["distributed_s"] + ckpt_total + startup
    return {"available": True, "episodes": PAPER_EPISODES, "n": 10, "iteration_s": it["distributed_s"],
            "checkpoints_s_total": ckpt_total, "startup_s": startup,
            "distributed_hours": dist / 3600, "single_process_hours": PAPER_EPISODES * it["single_process_s"] / 3600,
            "floor_hours": PAPER_EPISODES * it["floor_s"] / 3600,
            "iteration_needed_for_target_s": (TARGETS["hours_20k_episodes_n10"] * 3600 - ckpt_total - startup)
            / PAPER_EPISODES,
            "note": "the buffer keeps filling for the whole run (RSS grows by replay nbytes per agent); sampling "
                    "cost does not depend on how full it is"}


def _ms(x) -> str:
    return "-" if x != x else (f"{1e3 * x:.1f}" if x < 10 else f"{x:.0f}")


def _x(x) -> str:
    return "-" if x != x else f"{x:.2f}x"


def table_rows(r: dict) -> list[list[str]]:
    """figure | N | system | reference (what) | reference | system / reference (times and bytes: lower is better)."""
    rows = [["figure", "N", "system", "reference", "ref", "ratio"]]
    for key, f in r["figures"].items():
        s, rd, it, m = f["step"], f["round"], f["iteration"], f["memory"]
        rows += [
            ["1 step loop, ms/step (steps/s)", key,
             f"{_ms(s['distributed_step_s'])} ({s['distributed_steps_per_s']:.0f})", "in-process, same env + actors",
             f"{_ms(s['inprocess_step_s'])} ({s['inprocess_steps_per_s']:.0f})", _x(s["ratio_vs_inprocess"])],
            ["1 step loop, ms/step", key, _ms(s["distributed_step_s"]), "1 env step + 1 actor inference",
             _ms(s["env_step_s"] + s["one_act_s"]), _x(s["ratio_vs_env_step_plus_one_act"])],
            ["1 CPU per agent-step, µs (play only)", key,
             f"{_us(s['cpu_per_agent_step_s'])} ({_us(s['cpu_play_per_agent_step_s'])})", "target", "200",
             _x(ratio(s["cpu_per_agent_step_s"], 200e-6))],
            ["1 CPU of the env server per step, µs", key, _us(s["cpu_per_env_step_s"]), "-", "-", "-"],
            ["2 consensus round, ms", key, _ms(rd["zenoh_s"]), "raw TCP, same bytes", _ms(rd["tcp_s"]),
             _x(rd["ratio_vs_tcp"])],
            ["2 consensus round, ms", key, _ms(rd["zenoh_s"]), "gloo p2p, same tensors", _ms(rd["gloo_s"]),
             _x(rd["ratio_vs_gloo"])],
            ["2 consensus round, ms", key, _ms(rd["zenoh_s"]), "raw TCP + decode/check/mix", _ms(rd["tcp_mix_s"]),
             _x(rd["ratio_vs_tcp_mix"])],
            ["2 consensus round, shared memory off, ms", key, _ms(rd["zenoh_tcp_only_s"]), "raw TCP, same bytes",
             _ms(rd["tcp_s"]), _x(rd["tcp_only_ratio_vs_tcp"])],
            ["2 consensus round, shared memory off, ms", key, _ms(rd["zenoh_tcp_only_s"]), "gloo p2p, same tensors",
             _ms(rd["gloo_s"]), _x(rd["tcp_only_ratio_vs_gloo"])],
            ["3 training iteration, ms", key, _ms(it["distributed_s"]), "1 process, N learners in turn",
             _ms(it["single_process_s"]), _x(it["ratio_vs_single_process"])],
            ["3 training iteration, ms", key, _ms(it["distributed_s"]), "compute floor", _ms(it["floor_s"]),
             _x(it["ratio_vs_floor"])],
            ["4 idle agent RSS, MB (max)", key, _mb(m["idle_rss_mb_max"]), "same Learner+buffer, no Zenoh",
             _mb(m["bare_agent_rss_mb"]), _x(ratio(m["idle_rss_mb_max"], m["bare_agent_rss_mb"]))],
            ["4 replay buffer, MB", key, _mb(_g(m, "replay_nbytes") / 2**20), "each observation once",
             _mb(_g(m, "replay_lower_bound") / 2**20), _x(m["replay_ratio"])],
            ["5 bytes on the wire / round, MB", key, f"{_g(rd, 'bytes_per_round') / 1e6:.2f}",
             f"{rd['links_per_round']:.0f} links x 2 x raw float32", f"{_g(rd, 'raw_bytes_per_round') / 1e6:.2f}",
             _x(ratio(rd["bytes_per_round"], _g(rd, "raw_bytes_per_round")))],
        ]
    for n, c in (r.get("critic") or {}).items():
        if c:
            rows.append(["GNN critic gradient step, ms", n, _ms(c["gnn_step_s"]), "MLP critic", _ms(c["mlp_step_s"]),
                         _x(c["ratio_paired_median"])])
    return rows


def _us(x) -> str:
    return "-" if x != x else f"{1e6 * x:.0f}"


def _mb(x) -> str:
    return "-" if x != x else f"{x:.0f}"


def _print_table(rows: list[list[str]]) -> None:
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("  ".join(str(c).ljust(w) if i in (0, 3) else str(c).rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def print_report(r: dict) -> None:
    _print_table(r["table"])
    print("\nper-step critical path (mean ms; obs published -> next obs published, along the last agent to act):")
    parts = ("fanout", "agent_wake_decode", "act", "encode_put_action", "action_in_flight", "env_wake_decode",
             "env_step", "publish")
    rows = [["N", "cycle", *parts, "fan-out spread"]]
    for key, f in r["figures"].items():
        sp = f["step"].get("split") or {}
        if sp.get("available"):
            cp = sp["critical_path_mean_s"]
            rows.append([key, _ms(sp["cycle_s_mean"]), *(_ms(cp[p]) for p in parts), _ms(sp["fanout_spread_s"])])
    if len(rows) > 1:
        _print_table(rows)
    print("\nscaling at density 0.4 (ms; MB):")
    rows = [["N", "iteration", "1-process", "floor", "round", "TCP round", "gloo round", "links", "MB/round",
             "startup s"]]
    for key, f in r["figures"].items():
        it, rd = f["iteration"], f["round"]
        rows.append([key, _ms(it["distributed_s"]), _ms(it["single_process_s"]), _ms(it["floor_s"]), _ms(rd["zenoh_s"]),
                     _ms(rd["tcp_s"]), _ms(rd["gloo_s"]), f"{rd['links_per_round']:.0f}",
                     f"{rd['bytes_per_round'] / 1e6:.2f}", f"{f['scaling']['startup_s']:.0f}"])
    _print_table(rows)
    print("\nZenoh round phases (median ms per agent):")
    for key, f in r["figures"].items():
        ph = f["round"].get("phases_s") or {}
        if ph:
            print(f"  N={key}: " + ", ".join(f"{k} {_ms(v)}" for k, v in ph.items()))
    for key, lv in (r.get("lever_figures") or {}).items():
        print(f"\nlevers at N={key} (same N baseline in this run = 1.00x):")
        for name, v in lv["runs"].items():
            print(f"  {name:<48} step {_ms(v['step_s'])} ms ({_x(v['step_vs_baseline'])} of {_ms(v['baseline_step_s'])}), iteration "
                  f"{_ms(v['iteration_s'])} ms ({_x(v['iteration_vs_baseline'])}; {_x(v['iteration_vs_single_process'])} "
                  f"of single process), in-run round {_ms(v['in_run_round_s'])} ms ({_x(v['in_run_round_vs_baseline'])})")
        for name, v in lv["rounds"].items():
            print(f"  round harness {name:<34} {_ms(v['round_s'])} ms ({_x(v['vs_baseline'])}; {_x(v['vs_tcp'])} of TCP, "
                  f"{_x(v['vs_gloo'])} of gloo)")
    for kind, prof in (r.get("profile") or {}).items():
        if prof and prof.get("profile"):
            print(f"\npy-spy, N={prof['n']} {kind} (% of on-CPU samples):")
            for name, pr in prof["profile"].items():
                if isinstance(pr, dict) and pr.get("samples"):
                    ops = ", ".join(f"{k} {v}" for k, v in list(pr["ops_pct"].items())[:7])
                    print(f"  {name} ({pr['samples']} samples): {ops}")
    print("\ntargets:")
    for t in r["targets"]:
        unit = "" if t["unit"] == "x" else f" {t['unit']}"
        val = "-" if t["value"] != t["value"] else f"{t['value']:.2f}{unit if unit else 'x'}"
        print(f"  {t['verdict']:<5} {t['target']:<30} N={t['n']:<3} {val:>10}  (limit {t['limit']}{unit or 'x'}) "
              f"{t['what']}")
    ex = r["extrapolation"]
    if ex.get("available"):
        print(f"\n20,000 episodes at N=10: {ex['distributed_hours']:.2f} h distributed "
              f"({1e3 * ex['iteration_s']:.0f} ms/iteration), {ex['single_process_hours']:.2f} h in one process, "
              f"{ex['floor_hours']:.2f} h at the compute floor; the target needs <= "
              f"{1e3 * ex['iteration_needed_for_target_s']:.0f} ms/iteration")
    if r["skipped"]:
        print("\nskipped: " + "; ".join(r["skipped"]))
    if r["errors"]:
        print("\nerrors: " + "; ".join(f"{e['section']}: {e['error']}" for e in r["errors"]))
    m = r["meta"]
    print(f"\nmachine: {m['machine']['cpu_model']}, {m['machine']['cores_available']} cores; load at start "
          f"{m['load_at_start']}, at end {m['load_at_end']}; {m['duration_s']:.0f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N=3 only, few repetitions (< 2 minutes)")
    ap.add_argument("--agents", type=int, nargs="+", default=None, help="swarm sizes (default 3 10 20; quick: 3)")
    ap.add_argument("--out", default=None, help="default bench/results/bench.json (--monitor-only: monitor.json)")
    ap.add_argument("--work", default="/tmp/dpdac-bench", help="scratch folder for the runs")
    ap.add_argument("--task", default="formation")
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--density", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=0, help="consensus rounds per method (default 20; quick 8)")
    ap.add_argument("--iterations", type=int, default=0, help="in-process training iterations (default 20/8)")
    ap.add_argument("--train-episodes", type=int, default=0, help="training episodes per run (default 30/15)")
    ap.add_argument("--profile", action=argparse.BooleanOptionalAction, default=True,
                    help="a py-spy profiled run at --profile-n (full runs only)")
    ap.add_argument("--profile-n", type=int, default=10)
    ap.add_argument("--levers", action=argparse.BooleanOptionalAction, default=False,
                    help="measure the candidate fixes (bench/probe.py levers) at --levers-n (full runs only; the probe "
                         "still hooks the transport of before issue 16 and needs porting, so this is off)")
    ap.add_argument("--levers-n", type=int, nargs="+", default=[10])
    ap.add_argument("--lever-sets", nargs="+",
                    default=["local_topology", "shm_off"],
                    help="lever sets for distributed runs: bench/probe.py levers, and shm_off (--shared-memory false)")
    ap.add_argument("--lever-train-episodes", type=int, default=12)
    ap.add_argument("--round-lever-sets", nargs="+",
                    default=["local_topology", "shm_off"])
    ap.add_argument("--max-load", type=float, default=None,
                    help="wait until the 1-minute load is at most this (default 1.5 full, off quick; 0: never wait)")
    ap.add_argument("--max-wait", type=float, default=1200.0, help="longest wait for a quiet machine (s)")
    ap.add_argument("--gate-cores", type=float, default=None,
                    help="before each section wait until other processes use at most this many cores over 3 s "
                         "(default 0.25 full, off quick; 0: never)")
    ap.add_argument("--gate-max-s", type=float, default=120.0, help="longest such wait per section (s)")
    ap.add_argument("--gate-total-s", type=float, default=900.0, help="longest such waiting in all (s)")
    ap.add_argument("--monitor-pairs", type=int, default=0, metavar="K",
                    help="K paired runs per N, live monitor off then on (bench/monitor_pair.py); 0: none")
    ap.add_argument("--monitor-only", action="store_true", help="with --monitor-pairs: measure only that")
    ap.add_argument("--secure-cost", action="store_true",
                    help="measure only the secure mode's cost: a plain and a --secure run per N, back to back "
                         "(default N: 3 10)")
    args = ap.parse_args(argv)
    if args.monitor_only and not args.monitor_pairs:
        ap.error("--monitor-only needs --monitor-pairs K")
    if args.secure_cost and args.agents is None:
        args.agents = [3, 10]
    if args.out is None:
        args.out = ("bench/results/monitor.json" if args.monitor_only else
                    "bench/results/secure_cost.json" if args.secure_cost else "bench/results/bench.json")
    if args.agents is None:
        args.agents = [3] if args.quick else [3, 10, 20]
    if args.max_load is None:
        args.max_load = 0.0 if args.quick else 1.5
    if args.gate_cores is None:
        args.gate_cores = 0.0 if args.quick else 0.25
    if args.secure_cost:
        Bench(args).run_secure_cost()
        print(f"\nwrote {args.out}")
        return 0
    r = Bench(args).run()
    print()
    if args.monitor_only:
        for key, m in r["monitor"].items():
            print(f"N={key}: iteration with the monitor on / off {m['ratio_on_vs_off']:.3f}x over {m['pairs']} pairs "
                  f"(each pair: {', '.join(f'{x:.3f}' for x in m['pair_ratios'])}); the off runs differ by up to "
                  f"{m['noise_off_max_vs_min']:.3f}x among themselves")
        print(f"\nwrote {args.out}")
        return 0
    print_report(r)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
