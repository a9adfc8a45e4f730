"""Markdown tables from a ``python -m bench`` result, for docs/performance.md:

    python -m bench.report [bench/results/bench.json]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from bench.figures import extrapolate, figures, get, lever_figures, ms, table_rows, targets, times
from bench.probe import split_rows


def md_table(rows: list[list[str]]) -> str:
    head, *body = rows
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return "\n".join(out)


def render(r: dict) -> str:
    # derived figures are recomputed from the raw measurements, so an older result renders with today's code
    r["figures"] = figures(r)
    r["lever_figures"] = lever_figures(r)
    r["targets"] = targets(r)
    r["extrapolation"] = extrapolate(r)
    r["table"] = table_rows(r)
    m = r["meta"]["machine"]
    parts = [f"Machine: {m['cpu_model']}, nproc {m['nproc']} ({m['cores_available']} available), "
             f"{m['memory_gb']} GB; Python {m['python']}, torch {m['torch']}, eclipse-zenoh {m['eclipse_zenoh']}, "
             f"numpy {m['numpy']}; kernel {m['kernel']}.",
             f"Run: {r['meta']['started']}, {r['meta'].get('duration_s', float('nan')):.0f} s, load average at start "
             f"{r['meta']['load_at_start']}, at end {r['meta'].get('load_at_end')}"
             + (f", waited {r['meta']['quiet_wait']['waited_s']:.0f} s for load <= 1.5" if r["meta"].get("quiet_wait")
                else "") + ".", "", md_table(r["table"]), ""]
    rows = split_rows(r["figures"], ms)
    parts += ["Per-step critical path, mean ms (obs t published -> obs t+1 published, along the agent whose action "
              "came last):", "", md_table(rows), ""]
    rows = [["N", "iteration", "1 process", "floor", "Zenoh round", "TCP", "gloo", "links", "MB / round",
             "CPU per learning-off episode: agent / env server", "startup s"]]
    for n, f in r["figures"].items():
        it, rd = f["iteration"], f["round"]
        sw = (r["per_n"].get(n) or {}).get("swarm") or {}
        cpu_ep = (f"{ms(get(sw, 'cpu_learning_off', 'cpu_per_episode_s_agent_mean'))} / "
                  f"{ms(get(sw, 'cpu_learning_off', 'cpu_per_episode_s_env'))}")
        rows.append([n, ms(it["distributed_s"]), ms(it["single_process_s"]), ms(it["floor_s"]), ms(rd["zenoh_s"]),
                     ms(rd["tcp_s"]), ms(rd["gloo_s"]), f"{rd['links_per_round']:.0f}",
                     f"{rd['bytes_per_round'] / 1e6:.2f}", cpu_ep, f"{f['scaling']['startup_s']:.0f}"])
    parts += ["Scaling at density 0.4 (ms unless said):", "", md_table(rows), ""]
    rows = [["section", "s", "load before", "load after", "other processes' CPU during it, cores",
             "waited for quiet, s"]]
    for sec in r.get("loads", []):
        if sec["seconds"] < 1.0:
            continue
        gate = sec.get("gate") or {}
        rows.append([sec["section"], sec["seconds"], sec["load_before"][0] if sec["load_before"] else "-",
                     sec["load_after"][0] if sec["load_after"] else "-", sec.get("foreign_cores", "-"),
                     gate.get("waited_s", "-")])
    parts += ["Machine load per section (load averages include the benchmark's own processes; the fifth column "
              "is the CPU used meanwhile by processes outside the benchmark):", "", md_table(rows), ""]
    rows = [["N", "topology get", "encode+serve", "fetch params", "verdicts", "mix", "load", "decode+checks"]]
    for n, f in r["figures"].items():
        ph = f["round"].get("phases_s") or {}
        if ph:
            rows.append([n, *(ms(ph.get(k, float("nan"))) for k in ("topology", "serve_encode", "fetch_params",
                                                                       "verdicts", "mix", "load", "check_decode"))])
    parts += ["Zenoh round phases, median ms per agent:", "", md_table(rows), ""]
    rows = [["target", "N", "value", "limit", "verdict", "value / limit"]]
    for t in r["targets"]:
        v = "-" if t["value"] != t["value"] else f"{t['value']:.2f}"
        rows.append([t["what"], t["n"], v, t["limit"], t["verdict"], times(t["over_by"])])
    parts += ["Targets:", "", md_table(rows), ""]
    for n, lv in (r.get("lever_figures") or {}).items():
        rows = [["levers", "step ms (paired baseline)", "vs baseline", "iteration ms (paired baseline)", "vs baseline",
                 "vs 1 process", "vs floor", "in-run round ms (baseline)", "machine CPU ms per step (baseline)",
                 "idle RSS max MB (baseline)"]]
        for name, v in lv["runs"].items():
            rows.append([name, f"{ms(v['step_s'])} ({ms(v['baseline_step_s'])})", times(v["step_vs_baseline"]),
                         f"{ms(v['iteration_s'])} ({ms(v['baseline_iteration_s'])})",
                         times(v["iteration_vs_baseline"]), times(v["iteration_vs_single_process"]),
                         times(v["iteration_vs_floor"]), f"{ms(v['in_run_round_s'])} ({ms(v['baseline_in_run_round_s'])})",
                         f"{ms(v['cpu_per_step_s_learning_off'])} ({ms(v['baseline_cpu_per_step_s_learning_off'])})",
                         f"{v['idle_rss_mb_max']:.0f} ({v['baseline_idle_rss_mb_max']:.0f})"])
        for name, v in lv["rounds"].items():
            rows.append([f"round harness: {name}", "", "", "", "", "", "", f"{ms(v['round_s'])} ({times(v['vs_baseline'])}; "
                         f"{times(v['vs_tcp'])} TCP, {times(v['vs_gloo'])} gloo)", ""])
        rep = lv.get("baseline_repeats") or {}
        parts += [f"Levers at N={n}:", "", md_table(rows), "",
                  f"Baseline repeats at N={n} ({rep.get('runs', 0)} runs): step "
                  + ", ".join(ms(x) for x in rep.get("step_s", [])) + " ms; iteration "
                  + ", ".join(ms(x) for x in rep.get("iteration_s", [])) + " ms.", ""]
    for kind, prof in (r.get("profile") or {}).items():
        if prof and prof.get("profile"):
            parts.append(f"py-spy, N={prof['n']}, {kind} (% of on-CPU samples):")
            parts.append("")
            for name, pr in prof["profile"].items():
                if isinstance(pr, dict) and pr.get("samples"):
                    parts.append(f"- {name} ({pr['samples']} samples). Phases: "
                                 + ", ".join(f"{k} {v}" for k, v in pr["phases_pct"].items())
                                 + ". Operations: " + ", ".join(f"{k} {v}" for k, v in pr["ops_pct"].items()))
            parts.append("")
    ex = r.get("extrapolation") or {}
    if ex.get("available"):
        parts.append(f"20,000 episodes at N=10: {ex['distributed_hours']:.2f} h distributed "
                     f"({ms(ex['iteration_s'])} ms per iteration, + {ex['checkpoints_s_total']:.0f} s of checkpoints, "
                     f"+ {ex['startup_s']:.0f} s start-up), {ex['single_process_hours']:.2f} h in one process, "
                     f"{ex['floor_hours']:.2f} h at the compute floor. The 1.5 h target needs "
                     f"{ms(ex['iteration_needed_for_target_s'])} ms per iteration.")
    if r.get("skipped"):
        parts += ["", "Skipped: " + "; ".join(r["skipped"]) + "."]
    if r.get("errors"):
        parts += ["", "Errors: " + "; ".join(f"{e['section']}: {e['error']}" for e in r["errors"]) + "."]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rewrite = "--rewrite" in argv
    argv = [a for a in argv if a != "--rewrite"]
    path = Path(argv[0] if argv else "bench/results/bench.json")
    r = json.loads(path.read_text())
    print(render(r))
    if rewrite:   # store the recomputed derived figures (raw measurements untouched)
        from launch.common import write_json
        write_json(path, r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
