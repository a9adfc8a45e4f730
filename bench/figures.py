"""The benchmark's derived figures, from the raw measurements of a ``python -m bench`` result: ratios against
each reference, the issue's targets with PASS/MISS, the 20,000-episode extrapolation, and the printed and
markdown tables (``bench/run.py`` measures, ``bench/report.py`` renders an older result again)."""
from __future__ import annotations

from bench.common import ratio
from bench.probe import split_rows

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


def get(d, *path, default=float("nan")):
    for p in path:
        if not isinstance(d, dict) or p not in d or d[p] is None:
            return default
        d = d[p]
    return d


def figures(r: dict) -> dict:
    """Every figure per N, next to its reference, as ratios."""
    out = {}
    ncores = r["config"]["cores"]
    act1 = get(r, "micro", "actor_inference", "torch_warm_s")
    hop_rtt = get(r, "micro", "message_floor", "rtt_s", "median")
    hop_cpu = get(r, "micro", "message_floor", "cpu_per_exchange_s_echo")   # one end of one exchange
    for key, d in r["per_n"].items():
        n = int(key)
        ip, sw = d.get("inprocess") or {}, d.get("swarm") or {}
        rd = d.get("rounds") or {}
        f: dict = {}
        # 1. step loop
        dist_step = get(sw, "play_step_s_learning_off")
        in_step = get(ip, "step_loop", "step_s")
        env_step = get(ip, "step_loop", "env_per_step_s")
        cpu_off = sw.get("cpu_learning_off") or {}
        cpu_play = get(sw, "agent_cpu_play_per_step_s_learning_off")
        f["step"] = {"distributed_step_s": dist_step, "distributed_steps_per_s": ratio(1, dist_step),
                     # CPU per agent per step while learning is off, from /proc: everything an agent process did
                     # over those episodes (its round and ready report included), and the play phase alone
                     "cpu_per_agent_step_s": ratio(get(cpu_off, "cpu_per_episode_s_agent_mean"),
                                                   get(sw, "steps_per_episode")),
                     "cpu_per_env_step_s": ratio(get(cpu_off, "cpu_per_episode_s_env"), get(sw, "steps_per_episode")),
                     "cpu_play_per_agent_step_s": cpu_play,
                     "inprocess_step_s": in_step, "inprocess_steps_per_s": ratio(1, in_step),
                     "ratio_vs_inprocess": ratio(dist_step, in_step),
                     "env_step_s": env_step, "one_act_s": act1, "ratio_vs_env_step_plus_one_act":
                     ratio(dist_step, env_step + act1),
                     "split": sw.get("step_split"),
                     # the floor (bench/floor.py): one Zenoh exchange per agent per step costs each end hop_cpu, and
                     # the env server is one end of all N of them, one after another, before its env step
                     "floor_rtt_s": hop_rtt, "floor_cpu_per_exchange_s": hop_cpu,
                     "cpu_play_vs_floor": ratio(cpu_play, hop_cpu),
                     "floor_step_s": n * hop_cpu + env_step, "step_vs_floor": ratio(dist_step, n * hop_cpu + env_step)}
        # 2. round
        z, t, g, tm = (get(rd, m, "round_wall_s", "median") for m in ("zenoh", "tcp", "gloo", "tcp_mix"))
        zt = get(rd, "zenoh_tcp", "round_wall_s", "median")
        f["round"] = {"zenoh_s": z, "tcp_s": t, "gloo_s": g, "ratio_vs_tcp": ratio(z, t), "ratio_vs_gloo": ratio(z, g),
                      "zenoh_tcp_only_s": zt, "tcp_only_ratio_vs_tcp": ratio(zt, t),
                      "tcp_only_ratio_vs_gloo": ratio(zt, g), "shm_vs_tcp_only": ratio(z, zt),
                      "tcp_mix_s": tm, "ratio_vs_tcp_mix": ratio(z, tm),
                      "gloo_vs_tcp": ratio(g, t), "phases_s": get(rd, "zenoh", "phases_median_s", default={}),
                      "in_run_round_s_training": get(sw, "agent_round_s", "median"),
                      "in_run_round_s_learning_off": get(sw, "agent_round_s_learning_off", "median"),
                      "payload_bytes": get(rd, "zenoh", "payload_bytes"),
                      "bytes_per_round": get(rd, "zenoh", "bytes_per_round"),
                      "links_per_round": get(rd, "zenoh", "links_per_round"),
                      "raw_bytes_per_round": 2 * get(rd, "zenoh", "links_per_round") * 4 * get(d, "payload", "floats_total"),
                      "cpu_per_agent_round_s": get(d, "round_compute", "round_cpu_s")}
        # 3. iteration
        dist_it = get(sw, "iteration_s", "median")
        in_before = get(ip, "iteration_s", "median")
        in_after = get(d.get("inprocess_after") or {}, "iteration_s", "median")
        in_it = (in_before + in_after) / 2 if in_after == in_after else in_before   # the drift bracket's mean
        grads = get(ip, "gradient_steps_sum_s")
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
                              "play": get(sw, "play_s_training", "median"),
                              "train (agent median)": get(sw, "agent_train_s", "median"),
                              "round (agent median)": get(sw, "agent_round_s", "median")},
                          "single_process_parts_s": {k: get(ip, f"{k}_s", "median") for k in ("play", "train", "consensus")},
                          "cpu": sw.get("cpu")}
        # 4. memory
        mem = sw.get("memory") or {}
        rb = d.get("replay") or {}
        bare = d.get("bare_rss") or {}
        f["memory"] = {"idle_rss_mb_median": get(mem, "idle_rss_mb", "median"),
                       "idle_rss_mb_max": get(mem, "idle_rss_mb", "max"),
                       "training_rss_mb_median": get(mem, "training_rss_mb", "median"),
                       "peak_rss_mb_max": get(mem, "peak_rss_mb", "max"),
                       "idle_pss_mb_median": get(mem, "idle_pss_mb", "median"),
                       "bare_agent_rss_mb": get(bare, "learner", "agent_state_mb"),
                       "bare_agent_without_torch_optim_rss_mb": get(bare, "no_torch_optim", "agent_state_mb"),
                       "torch_import_rss_mb": get(bare, "learner", "torch_imported_mb"),
                       "ratio_idle_vs_bare": ratio(get(mem, "idle_rss_mb", "median"),
                                                   get(bare, "learner", "agent_state_mb")),
                       "replay_nbytes": get(rb, "nbytes"), "replay_lower_bound": get(rb, "lower_bound_bytes"),
                       "replay_ratio": get(rb, "ratio_to_lower_bound"),
                       "replay_obs_twice_ratio": get(rb, "ratio_obs_twice_to_lower_bound"),
                       "rss_at_full_buffer_mb": get(mem, "training_rss_mb", "median") + get(rb, "nbytes") / 2**20,
                       "env_server_rss_mb": get(mem, "env_server_rss_mb"), "total_rss_mb": get(mem, "total_rss_mb"),
                       "total_pss_mb": get(mem, "total_pss_mb")}
        f["scaling"] = {"n": n, "distributed_iteration_s": dist_it, "single_process_iteration_s": in_it,
                        "zenoh_round_s": z, "bytes_per_round": f["round"]["bytes_per_round"],
                        "links_per_round": f["round"]["links_per_round"], "startup_s": get(sw, "startup_s")}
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
            step = get(sw, "play_step_s_learning_off")
            it = get(sw, "iteration_s", "median")
            rows[levers] = {
                "baseline_step_s": get(bsw, "play_step_s_learning_off"),
                "baseline_iteration_s": get(bsw, "iteration_s", "median"),
                "baseline_in_run_round_s": get(bsw, "agent_round_s", "median"),
                "baseline_idle_rss_mb_max": get(bsw, "memory", "idle_rss_mb", "max"),
                "baseline_cpu_per_step_s_learning_off": ratio(get(bsw, "cpu_learning_off", "cpu_per_episode_s_total"),
                                                              get(bsw, "steps_per_episode")),
                "step_s": step, "step_vs_baseline": ratio(step, get(bsw, "play_step_s_learning_off")),
                "step_vs_env_step_plus_one_act": ratio(step, get(fig, "step", "env_step_s") + get(fig, "step", "one_act_s")),
                "iteration_s": it, "iteration_vs_baseline": ratio(it, get(bsw, "iteration_s", "median")),
                "iteration_vs_single_process": ratio(it, get(fig, "iteration", "single_process_s")),
                "iteration_vs_floor": ratio(it, get(fig, "iteration", "floor_s")),
                "in_run_round_s": get(sw, "agent_round_s", "median"),
                "in_run_round_vs_baseline": ratio(get(sw, "agent_round_s", "median"), get(bsw, "agent_round_s", "median")),
                "cpu_per_step_s_learning_off": ratio(get(sw, "cpu_learning_off", "cpu_per_episode_s_total"),
                                                     get(sw, "steps_per_episode")),
                "split": get(sw, "step_split", "critical_path_mean_s", default={}),
                "idle_rss_mb_max": get(sw, "memory", "idle_rss_mb", "max")}
        rounds_ = {}
        for levers, rd in (lv.get("rounds") or {}).items():
            if rd:
                z = get(rd, "round_wall_s", "median")
                rounds_[levers] = {"round_s": z, "vs_baseline": ratio(z, get(fig, "round", "zenoh_s")),
                                   "vs_tcp": ratio(z, get(fig, "round", "tcp_s")),
                                   "vs_gloo": ratio(z, get(fig, "round", "gloo_s")),
                                   "phases_s": rd.get("phases_median_s")}
        bases = [b for b in (lv.get("baselines") or {}).values() if b] + ([base.get("swarm")] if base.get("swarm") else [])
        spread = {"runs": len(bases),
                  "step_s": [get(b, "play_step_s_learning_off") for b in bases],
                  "iteration_s": [get(b, "iteration_s", "median") for b in bases]}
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
    crit = get(r, "critic", "10", "ratio_paired_median")
    add("gnn_vs_mlp_step_n10", 10, crit, TARGETS["gnn_vs_mlp_step_n10"], "GNN critic gradient step / MLP critic's")
    ex = extrapolate(r)
    add("hours_20k_episodes_n10", 10, get(ex, "distributed_hours"), TARGETS["hours_20k_episodes_n10"],
        "20,000 episodes at N=10, extrapolated (h)", unit="h")
    return rows


def extrapolate(r: dict) -> dict:
    f = r["figures"].get("10")
    if not f:
        return {"available": False, "why": "N=10 not measured"}
    it = f["iteration"]
    ck = get(r, "micro", "checkpoint")
    every = get(ck, "every_episodes", default=50)
    ckpt_total = PAPER_EPISODES / every * 10 * get(ck, "checkpoint_s", default=0.0) / r["config"]["cores"]
    startup = get(f, "scaling", "startup_s", default=0.0)
    dist = PAPER_EPISODES * it["distributed_s"] + ckpt_total + startup
    return {"available": True, "episodes": PAPER_EPISODES, "n": 10, "iteration_s": it["distributed_s"],
            "checkpoints_s_total": ckpt_total, "startup_s": startup,
            "distributed_hours": dist / 3600, "single_process_hours": PAPER_EPISODES * it["single_process_s"] / 3600,
            "floor_hours": PAPER_EPISODES * it["floor_s"] / 3600,
            "iteration_needed_for_target_s": (TARGETS["hours_20k_episodes_n10"] * 3600 - ckpt_total - startup)
            / PAPER_EPISODES,
            "note": "the buffer keeps filling for the whole run (RSS grows by replay nbytes per agent); sampling "
                    "cost does not depend on how full it is"}


def ms(x) -> str:
    return "-" if x != x else (f"{1e3 * x:.1f}" if x < 10 else f"{x:.0f}")


def times(x) -> str:
    return "-" if x != x else f"{x:.2f}x"


def table_rows(r: dict) -> list[list[str]]:
    """figure | N | system | reference (what) | reference | system / reference (times and bytes: lower is better)."""
    rows = [["figure", "N", "system", "reference", "ref", "ratio"]]
    for key, f in r["figures"].items():
        s, rd, it, m = f["step"], f["round"], f["iteration"], f["memory"]
        rows += [
            ["1 step loop, ms/step (steps/s)", key,
             f"{ms(s['distributed_step_s'])} ({s['distributed_steps_per_s']:.0f})", "in-process, same env + actors",
             f"{ms(s['inprocess_step_s'])} ({s['inprocess_steps_per_s']:.0f})", times(s["ratio_vs_inprocess"])],
            ["1 step loop, ms/step", key, ms(s["distributed_step_s"]), "1 env step + 1 actor inference",
             ms(s["env_step_s"] + s["one_act_s"]), times(s["ratio_vs_env_step_plus_one_act"])],
            ["1 CPU per agent-step, µs (play only)", key,
             f"{us(s['cpu_per_agent_step_s'])} ({us(s['cpu_play_per_agent_step_s'])})", "target", "200",
             times(ratio(s["cpu_per_agent_step_s"], 200e-6))],
            ["1 CPU of the env server per step, µs", key, us(s["cpu_per_env_step_s"]), "-", "-", "-"],
            ["1 CPU per agent-step, play only, µs", key, us(s.get("cpu_play_per_agent_step_s", float("nan"))),
             "1 Zenoh exchange, one end", us(s.get("floor_cpu_per_exchange_s", float("nan"))),
             times(s.get("cpu_play_vs_floor", float("nan")))],
            ["1 step loop, ms/step", key, ms(s["distributed_step_s"]), "N exchanges at the env + env step",
             ms(s.get("floor_step_s", float("nan"))), times(s.get("step_vs_floor", float("nan")))],
            ["2 consensus round, ms", key, ms(rd["zenoh_s"]), "raw TCP, same bytes", ms(rd["tcp_s"]),
             times(rd["ratio_vs_tcp"])],
            ["2 consensus round, ms", key, ms(rd["zenoh_s"]), "gloo p2p, same tensors", ms(rd["gloo_s"]),
             times(rd["ratio_vs_gloo"])],
            ["2 consensus round, ms", key, ms(rd["zenoh_s"]), "raw TCP + decode/check/mix", ms(rd["tcp_mix_s"]),
             times(rd["ratio_vs_tcp_mix"])],
            ["2 consensus round, shared memory off, ms", key, ms(rd["zenoh_tcp_only_s"]), "raw TCP, same bytes",
             ms(rd["tcp_s"]), times(rd["tcp_only_ratio_vs_tcp"])],
            ["2 consensus round, shared memory off, ms", key, ms(rd["zenoh_tcp_only_s"]), "gloo p2p, same tensors",
             ms(rd["gloo_s"]), times(rd["tcp_only_ratio_vs_gloo"])],
            ["3 training iteration, ms", key, ms(it["distributed_s"]), "1 process, N learners in turn",
             ms(it["single_process_s"]), times(it["ratio_vs_single_process"])],
            ["3 training iteration, ms", key, ms(it["distributed_s"]), "compute floor", ms(it["floor_s"]),
             times(it["ratio_vs_floor"])],
            ["4 idle agent RSS, MB (max)", key, mb(m["idle_rss_mb_max"]), "same Learner+buffer, no Zenoh",
             mb(m["bare_agent_rss_mb"]), times(ratio(m["idle_rss_mb_max"], m["bare_agent_rss_mb"]))],
            ["4 replay buffer, MB", key, mb(get(m, "replay_nbytes") / 2**20), "each observation once",
             mb(get(m, "replay_lower_bound") / 2**20), times(m["replay_ratio"])],
            ["5 bytes on the wire / round, MB", key, f"{get(rd, 'bytes_per_round') / 1e6:.2f}",
             f"{rd['links_per_round']:.0f} links x 2 x raw float32", f"{get(rd, 'raw_bytes_per_round') / 1e6:.2f}",
             times(ratio(rd["bytes_per_round"], get(rd, "raw_bytes_per_round")))],
        ]
    for n, c in (r.get("critic") or {}).items():
        if c:
            rows.append(["GNN critic gradient step, ms", n, ms(c["gnn_step_s"]), "MLP critic", ms(c["mlp_step_s"]),
                         times(c["ratio_paired_median"])])
    return rows


def us(x) -> str:
    return "-" if x != x else f"{1e6 * x:.0f}"


def mb(x) -> str:
    return "-" if x != x else f"{x:.0f}"


def print_table(rows: list[list[str]]) -> None:
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("  ".join(str(c).ljust(w) if i in (0, 3) else str(c).rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def print_report(r: dict) -> None:
    print_table(r["table"])
    print("\nper-step critical path (mean ms; obs published -> next obs published, along the last agent to act):")
    rows = split_rows(r["figures"], ms)
    if len(rows) > 1:
        print_table(rows)
    print("\nscaling at density 0.4 (ms; MB):")
    rows = [["N", "iteration", "1-process", "floor", "round", "TCP round", "gloo round", "links", "MB/round",
             "startup s"]]
    for key, f in r["figures"].items():
        it, rd = f["iteration"], f["round"]
        rows.append([key, ms(it["distributed_s"]), ms(it["single_process_s"]), ms(it["floor_s"]), ms(rd["zenoh_s"]),
                     ms(rd["tcp_s"]), ms(rd["gloo_s"]), f"{rd['links_per_round']:.0f}",
                     f"{rd['bytes_per_round'] / 1e6:.2f}", f"{f['scaling']['startup_s']:.0f}"])
    print_table(rows)
    print("\nZenoh round phases (median ms per agent):")
    for key, f in r["figures"].items():
        ph = f["round"].get("phases_s") or {}
        if ph:
            print(f"  N={key}: " + ", ".join(f"{k} {ms(v)}" for k, v in ph.items()))
    for key, lv in (r.get("lever_figures") or {}).items():
        print(f"\nlevers at N={key} (same N baseline in this run = 1.00x):")
        for name, v in lv["runs"].items():
            print(f"  {name:<48} step {ms(v['step_s'])} ms ({times(v['step_vs_baseline'])} of {ms(v['baseline_step_s'])}), iteration "
                  f"{ms(v['iteration_s'])} ms ({times(v['iteration_vs_baseline'])}; {times(v['iteration_vs_single_process'])} "
                  f"of single process), in-run round {ms(v['in_run_round_s'])} ms ({times(v['in_run_round_vs_baseline'])})")
        for name, v in lv["rounds"].items():
            print(f"  round harness {name:<34} {ms(v['round_s'])} ms ({times(v['vs_baseline'])}; {times(v['vs_tcp'])} of TCP, "
                  f"{times(v['vs_gloo'])} of gloo)")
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
