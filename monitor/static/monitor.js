// The monitor page: one EventSource on /events, a "state" event with everything, then "update" events with what is
// new. Curves are drawn with the vendored uPlot; the round's graph is an SVG drawn here.
"use strict";

const COLOURS = ["#1d3557", "#e63946", "#2a9d3f", "#f4a261", "#6a4c93", "#118ab2", "#8d6e63", "#ef476f",
                 "#06d6a0", "#ffb703", "#3a86ff", "#8338ec", "#fb5607", "#588157", "#ff006e", "#495057"];
const STATUS_TEXT = {mixed: "mixed both ways", one_way: "mixed one way", dropped_by_peer: "dropped by the peer",
                     failed: "failed", injected: "removed by link-failure injection"};
const ENV_CHARTS = [
  {id: "return", title: "team return", fields: [["team_return", "team return"]]},
  {id: "cost", title: "team cost and threshold b̄", fields: [["team_cost", "team cost"]], threshold: true},
  {id: "disagreement", title: "consensus disagreement max‖x_i − x̄‖ (sketch)", fields: [["disagreement", "disagreement"]]},
  {id: "time", title: "episode time, s", fields: [["play_s", "play"], ["train_s_mean", "train"],
                                                  ["round_s_mean", "round"], ["episode_s", "whole episode"]]},
];
const AGENT_CHARTS = [{id: "lambda", title: "λ per agent", field: "lambda"},
                      {id: "alpha", title: "α per agent", field: "alpha"}];

const state = {run: {}, series: {}, faults: [], processes: [], graph: null};
const charts = {};
window.monitor = {state, charts};

function el(tag, attrs = {}, text) {
  const node = document.createElementNS(tag === "svg" || attrs.svg ? "http://www.w3.org/2000/svg"
                                        : "http://www.w3.org/1999/xhtml", tag);
  for (const [k, v] of Object.entries(attrs)) if (k !== "svg") node.setAttribute(k, v);
  if (text !== undefined) node.textContent = text;
  return node;
}

function fmt(v, digits = 2) {
  if (v === null || v === undefined) return "–";
  return Math.abs(v) >= 1000 ? v.toFixed(0) : v.toFixed(digits);
}

// --- data ------------------------------------------------------------------------------------------------------
function merge(view, replace) {
  if (replace) { state.series = {}; state.faults = []; }
  for (const [name, cols] of Object.entries(view.series || {})) {
    const have = state.series[name] || (state.series[name] = {});
    for (const [field, values] of Object.entries(cols)) have[field] = (have[field] || []).concat(values);
  }
  state.faults = state.faults.concat(view.faults || []);
  state.run = view.run; state.processes = view.processes; state.graph = view.graph;
  state.rejected = view.rejected;
}

function agentNames() {
  const n = state.run.n_agents || 0;
  const seen = Object.keys(state.series).filter(k => k.startsWith("agent_")).map(k => +k.slice(6));
  const count = Math.max(n, seen.length ? Math.max(...seen) + 1 : 0);
  return Array.from({length: count}, (_, i) => "agent_" + i);
}

// --- curves ----------------------------------------------------------------------------------------------------
function faultMarks(u) {
  const ctx = u.ctx, top = u.bbox.top, height = u.bbox.height;
  ctx.save();
  ctx.lineWidth = 1.5 * devicePixelRatio;
  ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
  for (const f of state.faults) {
    const x = u.valToPos(f.episode, "x", true);
    if (!(x >= u.bbox.left && x <= u.bbox.left + u.bbox.width)) continue;
    ctx.strokeStyle = f.source === "liveliness" ? "#999" : "#d62828";
    ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
  }
  ctx.restore();
}

function makeChart(id, title, seriesDefs) {
  const box = document.getElementById("charts");
  let holder = document.getElementById("chart-" + id);
  if (holder) holder.remove();
  holder = el("div", {id: "chart-" + id, class: "chart"});
  holder.appendChild(el("h3", {}, title));
  box.appendChild(holder);
  const width = Math.max(260, Math.floor(box.clientWidth / 3) - 16);
  const opts = {width, height: 190, legend: {show: true}, cursor: {drag: {x: true, y: false}},
                scales: {x: {time: false}}, series: [{label: "episode"}, ...seriesDefs],
                axes: [{label: "episode", size: 36}, {size: 48}], hooks: {draw: [faultMarks]}};
  const empty = [[], ...seriesDefs.map(() => [])];
  charts[id] = new uPlot(opts, empty, holder);
  charts[id].agentCount = seriesDefs.length;
}

function buildCharts() {
  for (const c of ENV_CHARTS) {
    if (charts[c.id]) continue;
    const defs = c.fields.map(([, label], k) => ({label, stroke: COLOURS[k], width: 1.5}));
    if (c.threshold) defs.push({label: "b̄", stroke: "#d62828", dash: [6, 4], width: 1.2});
    makeChart(c.id, c.title, defs);
  }
  const names = agentNames();
  for (const c of AGENT_CHARTS) {
    if (charts[c.id] && charts[c.id].agentCount === names.length) continue;
    if (!names.length) continue;
    if (charts[c.id]) charts[c.id].destroy();
    makeChart(c.id, c.title, names.map((name, i) => ({label: String(i), stroke: COLOURS[i % COLOURS.length],
                                                     width: 1.2})));
  }
}

function drawCharts() {
  buildCharts();
  const env = state.series.env || {episode: []};
  for (const c of ENV_CHARTS) {
    const data = [env.episode, ...c.fields.map(([field]) => env[field] || env.episode.map(() => null))];
    if (c.threshold) data.push(env.episode.map(() => state.run.threshold ?? null));
    charts[c.id].setData(data);
  }
  const names = agentNames();
  if (!names.length) return;
  const episodes = new Set();
  for (const name of names) for (const e of (state.series[name] || {episode: []}).episode) episodes.add(e);
  const xs = Array.from(episodes).sort((a, b) => a - b);
  const at = new Map(xs.map((e, k) => [e, k]));
  for (const c of AGENT_CHARTS) {
    const data = [xs];
    for (const name of names) {
      const s = state.series[name], col = xs.map(() => null);
      if (s) s.episode.forEach((e, k) => { col[at.get(e)] = s[c.field][k]; });
      data.push(col);
    }
    charts[c.id].setData(data);
  }
}

// --- the round's graph -----------------------------------------------------------------------------------------
function drawGraph() {
  const svg = document.getElementById("graph");
  svg.replaceChildren();
  const g = state.graph;
  document.getElementById("round").textContent = g ? g.round : "–";
  if (!g) return;
  const n = g.nodes.length;
  const pos = g.nodes.map((_, i) => [Math.cos(2 * Math.PI * i / n - Math.PI / 2), Math.sin(2 * Math.PI * i / n - Math.PI / 2)]);
  const alive = new Map(state.processes.filter(p => p.index !== null).map(p => [p.index, p.alive]));
  for (const l of g.links) {
    const [a, b] = [pos[l.source], pos[l.target]];
    const line = el("line", {svg: 1, x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: "link " + l.status,
                             "data-status": l.status, "data-source": l.source, "data-target": l.target,
                             "data-weight": l.weight});
    line.appendChild(el("title", {svg: 1}, `agent ${l.source} – agent ${l.target}: ${STATUS_TEXT[l.status]}` +
                        (l.status === "injected" ? "" : `, Metropolis weight w = ${l.weight.toFixed(4)}`)));
    svg.appendChild(line);
  }
  for (const node of g.nodes) {
    const [x, y] = pos[node.id];
    const dead = alive.get(node.id) === false;
    const c = el("circle", {svg: 1, cx: x, cy: y, r: 0.1, class: "node" + (dead ? " dead" : ""), "data-id": node.id});
    c.appendChild(el("title", {svg: 1}, `agent ${node.id}: degree ${node.degree}, w(i,i) = ${node.w_self.toFixed(4)}` +
                     (node.self_weight !== null ? `, self weight after failed links ${node.self_weight.toFixed(4)}`
                                                : ", no report for this round")));
    svg.appendChild(c);
    svg.appendChild(el("text", {svg: 1, x, y}, String(node.id)));
  }
}

// --- tables ----------------------------------------------------------------------------------------------------
function drawProcesses() {
  const body = document.querySelector("#processes tbody");
  body.replaceChildren();
  for (const p of state.processes) {
    const tr = el("tr", {class: p.alive === false ? "dead" : "", "data-name": p.name,
                         "data-alive": String(p.alive)});
    const reasons = Object.entries(p.rejects).map(([k, v]) => `${k} ${v}`).join(", ");
    const cells = [[p.name], [p.host ?? "–"], [p.pid ?? "–", "num"],
                   [p.alive === null ? "?" : p.alive ? "alive" : "dead", p.alive ? "yes" : p.alive === false ? "no" : ""],
                   [p.episode ?? "–", "num"], [fmt(p.cpu_s, 1), "num"], [fmt(p.rss_mb, 0), "num"],
                   [p.missed ?? "–", "num"], [p.rejected ? `${p.rejected}: ${reasons}` : "0"]];
    for (const [text, cls] of cells) tr.appendChild(el("td", cls ? {class: cls} : {}, String(text)));
    body.appendChild(tr);
  }
  const mine = Object.entries(state.rejected || {});
  document.getElementById("monitor-rejects").textContent =
    mine.length ? "rejected by the monitor: " + mine.map(([k, v]) => `${k} ${v}`).join(", ") : "";
}

function drawFaults() {
  const body = document.querySelector("#faults tbody");
  body.replaceChildren();
  for (const f of state.faults.slice(-200).reverse()) {
    const tr = el("tr");
    for (const text of [f.episode, f.kind, f.target, f.action, f.source]) tr.appendChild(el("td", {}, String(text)));
    body.appendChild(tr);
  }
}

function drawHeader() {
  const r = state.run;
  document.getElementById("run").textContent =
    `run ${r.run_id}` + (r.settings_known ? ` · ${r.algo} on ${r.task} · N = ${r.n_agents}` : " · waiting for the env server");
  const env = state.series.env;
  const done = env ? env.episode.length : 0;
  document.getElementById("progress").textContent = `episodes logged ${done}` + (r.episodes ? ` of ${r.episodes}` : "");
}

function draw() {
  drawHeader(); drawProcesses(); drawGraph(); drawCharts(); drawFaults();
}

// --- the event stream ------------------------------------------------------------------------------------------
function connect() {
  const badge = document.getElementById("link");
  const source = new EventSource("/events");
  source.addEventListener("state", ev => { merge(JSON.parse(ev.data), true); draw(); });
  source.addEventListener("update", ev => { merge(JSON.parse(ev.data), false); draw(); });
  source.onopen = () => { badge.textContent = "live"; badge.className = "badge live"; };
  source.onerror = () => { badge.textContent = "reconnecting"; badge.className = "badge"; };
}

connect();
