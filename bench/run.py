"""The benchmark suite: how fast and how lean the swarm is, each figure beside its reference, measured in the
same run, as ratios.

    python -m bench                 # full: N = 3, 10, 20 (waits for a quiet machine first)
    python -m bench --quick         # N = 3 only, few repetitions (< 2 minutes)
    python -m bench --agents 3 10   # choose the swarm sizes
    python -m bench --secure-cost   # only the secure mode's cost: plain and --secure runs, N = 3 and 10

Writes ``--out`` (default ``bench/results/bench.json``) and prints the table. Sections, per N:

1. step loop: env steps/s of a real ``launch/run_swarm.py`` run before training starts (play_s in
   metrics.csv) vs one process stepping the same env with the same actors; with ``--trace``, the per-step
   critical path from the system's own trace hooks (``bench.probe``);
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
from bench.figures import extrapolate, figures, get, lever_figures, print_report, table_rows, targets
from launch import common as launch_common
from launch.common import cores, machine

LEVERS = ("shm_off",)   # switches of the system the lever runs try: --shared-memory false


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
                                    out=self.work / f"swarm_n{n}", seed=a.seed, log=self.log, probe=a.trace,
                                    extra=["--density", str(a.density)])
        # the reference again, right after the swarm: these machines drift by up to 2x within an hour, so the
        # iteration ratio is taken against the mean of the reference before and after the run it is compared with
        res["inprocess_after"] = self.section(
            f"N={n} in-process iteration again, after the distributed run (drift bracket)",
            inprocess.training_iteration, n, task=a.task, hidden=a.hidden, seed=a.seed,
            iterations=a.iterations or (6 if quick else (10 if n <= 10 else 4)))
        before, after = (get(res, k, "iteration_s", "median") for k in ("inprocess", "inprocess_after"))
        if before == before and after == after:   # (not NaN)
            self.log(f"N={n} reference iteration {before * 1e3:.1f} ms before the run, {after * 1e3:.1f} ms after "
                     f"({after / before:.2f}x)")
        return res

    def measure_levers(self) -> dict:
        """Settings the profile points at (LEVERS: switches of the system itself, never code it does not contain),
        each run measured against a baseline run of the same N right before it."""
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
                    seed=a.seed, log=self.log, extra=["--density", str(a.density), *flags])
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
        from bench import floor, micro, profile, swarm_runs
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
            "message_floor": self.section("Zenoh message floor: ping-pong between two processes", floor.message_floor,
                                          exchanges=1000 if a.quick else 3000),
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
                "play_step_s_learning_off": ratio(get(res, "secure", "play_step_s_learning_off"),
                                                  get(res, "plain", "play_step_s_learning_off")),
                "play_step_s_training": ratio(get(res, "secure", "play_step_s_training"),
                                              get(res, "plain", "play_step_s_training")),
                "agent_round_s": ratio(get(res, "secure", "agent_round_s", "median"),
                                       get(res, "plain", "agent_round_s", "median")),
                "iteration_s": ratio(get(res, "secure", "iteration_s", "median"),
                                     get(res, "plain", "iteration_s", "median")),
            }
            self.log(f"N={n} secure/plain: " + ", ".join(f"{k} {v:.2f}x" for k, v in res["secure_over_plain"].items()))
            r["secure"][str(n)] = res
            self.save()
        return r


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
                    help="measure the levers (--lever-sets) at --levers-n against paired baselines (full runs only)")
    ap.add_argument("--levers-n", type=int, nargs="+", default=[10])
    ap.add_argument("--lever-sets", nargs="+", default=["shm_off"],
                    help="lever sets (comma lists) for distributed runs: shm_off (--shared-memory false)")
    ap.add_argument("--lever-train-episodes", type=int, default=12)
    ap.add_argument("--round-lever-sets", nargs="+", default=["shm_off"],
                    help="lever sets for the consensus-round harness: shm_off")
    ap.add_argument("--trace", action="store_true",
                    help="trace the per-N distributed run (DPDAC_TRACE: the env server's and agents' per-step stamps) "
                         "and report its critical path (bench/probe.py)")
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
    unknown = sorted({x for s in [*args.lever_sets, *args.round_lever_sets] for x in s.split(",")} - set(LEVERS))
    if unknown:
        ap.error(f"unknown levers {', '.join(unknown)}: choose from {', '.join(LEVERS)}")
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
