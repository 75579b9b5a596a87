// The page of `fibercouple serve`: an index of every entry and one page per entry, refreshed every few seconds.
// Everything from the server is shown as text (textContent), never as markup: a run folder is untrusted.
"use strict";

const REFRESH_MS = 2000;
const main = document.getElementById("main");
const statusLine = document.getElementById("status");
let view = null; // {route, etag, plots: {name: uPlot}, timer}
// The page's own timings (ms since the page began): when each refresh started, had its data, and was drawn.
window.fibercoupleTimings = [];

// -- small helpers ----------------------------------------------------------------------------------------------
function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === null || value === undefined) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

function fmt(value, digits = 3) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "number") return Number.isInteger(value) ? String(value) : value.toPrecision(digits);
  return String(value);
}

function pct(value) {
  return value === null || value === undefined ? "–" : (100 * value).toFixed(1) + " %";
}

function ago(seconds) {
  const s = Date.now() / 1000 - seconds;
  if (s < 90) return Math.max(0, Math.round(s)) + " s ago";
  if (s < 5400) return Math.round(s / 60) + " min ago";
  if (s < 172800) return (s / 3600).toFixed(1) + " h ago";
  return new Date(seconds * 1000).toISOString().slice(0, 16).replace("T", " ");
}

function stateBadge(state) {
  return el("span", { class: "state state-" + state, "data-state": state, text: state });
}

function entryLink(id, text) {
  return el("a", { href: "#/entry/" + encodeURIComponent(id), text: text });
}

function fileUrl(id, name) {
  return "/api/file?id=" + encodeURIComponent(id) + "&name=" + encodeURIComponent(name);
}

function table(headers, rows) {
  const head = el("tr", {}, ...headers.map((h) => el("th", { text: h })));
  const body = rows.map((cells) => el("tr", {}, ...cells.map((c) => (c instanceof Node ? el("td", {}, c) : el("td", { text: fmt(c) })))));
  return el("table", {}, el("thead", {}, head), el("tbody", {}, ...body));
}

function facts(pairs) {
  const dl = el("dl", { class: "facts" });
  for (const [key, value] of pairs) {
    if (value === null || value === undefined) continue;
    dl.append(el("dt", { text: key }), el("dd", { text: typeof value === "object" ? JSON.stringify(value) : fmt(value, 4) }));
  }
  return dl;
}

// -- plots (uPlot) ----------------------------------------------------------------------------------------------
const COLORS = ["#1d3557", "#e63946", "#2a9d8f", "#f4a261", "#6a4c93"];

function plot(name, title, xLabel, yLabel, labels, data, extras, colors = COLORS) {
  // One uPlot per name: created on the first render, given new data after (its zoom and size are kept).
  const holder = view.holders[name] || el("div", { class: "plot", id: "plot-" + name });
  view.holders[name] = holder;
  holder.dataset.points = String(data[0].length);
  if (view.plots[name]) {
    view.plots[name].extras = extras;
    view.plots[name].setData(data);
    return holder;
  }
  const width = Math.max(400, Math.min(1150, main.clientWidth - 20));
  const opts = {
    title: title,
    width: width,
    height: 280,
    scales: { x: { time: false } },
    axes: [{ label: xLabel }, { label: yLabel }],
    series: [{ label: xLabel }, ...labels.map((label, i) => ({ label: label, stroke: colors[i % colors.length], width: 1.5, spanGaps: true, points: { show: false } }))],
    hooks: { draw: [(u) => drawExtras(u, u.extras || {})] },
  };
  const chart = new uPlot(opts, data, holder);
  chart.extras = extras;
  view.plots[name] = chart;
  return holder;
}

function drawExtras(u, extras) {
  // Horizontal lines (threshold, goal), vertical marks (re-couplings) and shaded spans (laser off).
  const ctx = u.ctx;
  const { left, top, width, height } = u.bbox;
  ctx.save();
  for (const [a, b] of extras.spans || []) {
    const x0 = u.valToPos(a, "x", true);
    const x1 = u.valToPos(b === null ? u.scales.x.max : b, "x", true);
    ctx.fillStyle = "rgba(0,0,0,0.08)";
    ctx.fillRect(Math.max(left, x0), top, Math.min(left + width, x1) - Math.max(left, x0), height);
  }
  for (const line of extras.hlines || []) {
    if (line.value === null) continue;
    const y = u.valToPos(line.value, "y", true);
    ctx.strokeStyle = line.color;
    ctx.setLineDash([6, 4]);
    ctx.beginPath();
    ctx.moveTo(left, y);
    ctx.lineTo(left + width, y);
    ctx.stroke();
  }
  ctx.setLineDash([]);
  for (const mark of extras.vmarks || []) {
    const x = u.valToPos(mark.at, "x", true);
    if (x < left || x > left + width) continue;
    ctx.strokeStyle = mark.color;
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, top + 8);
    ctx.stroke();
  }
  ctx.restore();
}

// -- the views --------------------------------------------------------------------------------------------------
function summaryText(entry) {
  const s = entry.summary || {};
  const f = entry.figures || {};
  switch (entry.kind) {
    case "run":
      return [`${fmt(s.algo)}${s.residual ? " over " + s.residual : ""}, seed ${fmt(s.seed)}, ${fmt(s.bench)}`, `step ${fmt(f.steps)} of ${fmt(s.steps)}, success ${pct(f.success_last_100)} (last 100 episodes)` + (f.evaluation ? `, evaluation p_goal ${pct(f.evaluation.p_goal)} at ${fmt(f.evaluation.step)}` : "")];
    case "episodes":
      return [`${fmt(s.source)}, ${fmt(s.bench)}`, `${fmt(f.episodes)} episodes, success ${pct(f.success)}`];
    case "hold":
      return [`${fmt(s.coupler)}, threshold ${fmt(s.threshold)}, goal ${fmt(s.goal)}`, `${fmt(f.readings)} readings over ${fmt(f.hours)} h, P ${fmt(f.power)}, above the threshold ${pct(f.fraction_above)}, ${fmt(f.recouplings)} re-couplings`];
    case "study":
      return [`${fmt(s.study)} at scale ${fmt(s.scale)}`, `${fmt(f.done)} of ${fmt(f.runs)} runs done, ${fmt(f.running)} running, ${fmt(f.failed)} failed`];
    case "commission":
      return [s.axes ? Object.keys(s.axes).join(", ") : "", `${fmt(f.done)} of ${fmt(f.stages)} stages done` + (f.last ? `, last: ${f.last}` : "")];
    case "compare":
      return [`${fmt(s.protocol)} at goal ${fmt(s.goal)}, ${fmt(s.tries)} tries`, `${(f.contenders || []).join(", ")}; most reached: ${fmt(f.best)}`];
    case "evaluations":
      return [`${fmt(s.protocol)} at step ${fmt(s.step)}, goal ${fmt(s.goal)}`, `${fmt(f.results)} results` + (f.reached !== null && f.reached !== undefined ? `, reached ${pct(f.reached)}` : "") + (f.p_goal !== null && f.p_goal !== undefined ? `, p_goal ${pct(f.p_goal)}` : "")];
    default:
      return ["", ""];
  }
}

function renderIndex(data) {
  document.getElementById("roots").textContent = data.roots.join(" · ");
  const rows = data.entries.map((e) => {
    const [what, figures] = summaryText(e);
    const row = el("tr", { "data-id": e.id, "data-kind": e.kind, "data-state": e.state },
      el("td", {}, entryLink(e.id, e.name)),
      el("td", { text: e.kind }),
      el("td", {}, stateBadge(e.state)),
      el("td", { text: ago(e.updated) }),
      el("td", { text: what }),
      el("td", {}, e.problem ? el("span", { class: "problem", text: e.problem }) : figures,
        e.reason ? el("div", { class: "reason", text: "why: " + e.reason }) : null));
    return row;
  });
  const head = el("tr", {}, ...["", "kind", "state", "updated", "what", "figures"].map((h) => el("th", { text: h })));
  main.replaceChildren(el("h1", { text: `${data.entries.length} runs, sessions, studies, commissionings and results` }),
    el("table", { id: "index" }, el("thead", {}, head), el("tbody", {}, ...rows)));
  if (!data.entries.length) main.append(el("p", { class: "muted", text: "Nothing here yet: the page shows folders as soon as a command starts writing them." }));
}

function header(page) {
  // The state's why, at the top: a failed entry's reason, and how to stop a running one (the page only reads).
  const [what, figures] = summaryText(page);
  return [el("h1", {}, page.name + " ", stateBadge(page.state)),
    page.reason ? el("p", { class: "reason", id: "reason", text: "why it " + page.state + ": " + page.reason }) : null,
    page.pid ? el("p", { class: "stop", id: "stop", text: `running as PID ${page.pid}; to stop it safely (every axis stopped, its files written): ${page.stop_command}` }) : null,
    el("p", {}, `${page.kind}: ${what}. ${figures}.`),
    page.problem ? el("p", { class: "problem", text: page.problem }) : null];
}

function hoursText(hours) {
  if (hours === null || hours === undefined) return "–";
  return hours < 72 ? hours.toFixed(1) + " h" : (hours / 24).toFixed(1) + " d";
}

function holdNow(page) {
  const now = page.now;
  if (!now) return null;
  const doing = now.state === "re-coupling" ? `re-coupling: episode ${fmt(now.episode)} of ${fmt(now.max_episodes)}, step ${fmt(now.step)}` : now.state;
  const alert = page.last_alert ? `${page.last_alert.kind} at ${fmt(page.last_alert.hours, 4)} h: ${page.last_alert.message}` : "none";
  return el("div", { id: "now", "data-state": now.state }, facts([["now", doing], ["power", now.power], ["at (h)", now.hours], ["last alert", alert], ["written", now.updated]]));
}

function traceSection(page) {
  // A cavity table's last scanned trace: the transmission, each peak the reading found ticked at the top (HG00 green).
  const t = page.trace;
  if (!t) return [];
  const marks = t.peaks.map(([at]) => ({ at: at, color: Math.abs(at) < 0.02 ? "#2a9d8f" : "#6c757d" }));
  const shown = plot("trace", "the cavity's last trace (ticks: the peaks found, HG00's green)", "detuning from HG00 (FSR)", "transmission (V)",
    ["transmission"], [t.detuning_fsr, t.volts], { vmarks: marks });
  shown.dataset.peaks = String(t.peaks.length);
  return [el("h2", { text: "trace" }),
    el("p", { id: "trace-matching", text: `mode-matching ${pct(t.matching)}: HG00's peak over the sum of the ${t.peaks.length} peaks found` }), shown];
}

function travelSection(page) {
  const c = page.counters;
  const parts = [el("h2", { text: "travel" })];
  if (page.travel.length) {
    parts.push(el("div", { id: "travel" }, table(["axis", "counter", "room down", "room up", "left", "drift (steps/h)", "runs out in"],
      page.travel.map((t) => [t.axis, t.counter_steps, t.room_down_steps, t.room_up_steps, pct(t.share_left),
        t.drift_steps_per_h === null ? "–" : `${t.drift_steps_per_h.toFixed(0)} ± ${fmt(t.drift_sd_steps_per_h, 2)}`, hoursText(t.hours_left)]))));
  } else parts.push(el("p", { class: "muted", text: "no travel figures yet" }));
  if (!page.last_alert) parts.push(el("p", { class: "muted", id: "last-alert", text: "no alert raised" }));
  else parts.push(el("p", { id: "last-alert", text: `last alert: ${page.last_alert.kind} at ${fmt(page.last_alert.hours, 4)} h: ${page.last_alert.message}` }));
  const names = Object.keys(c.axes);
  if (c.hours.length && names.length) {
    // Each counter as a share of its window: 0 the low edge, 1 the high one.
    const share = names.map((n) => {
      const [lo, hi] = c.window[n] || [null, null];
      return c.axes[n].map((v) => (v === null || lo === null || hi === null ? null : (v - lo) / (hi - lo)));
    });
    const counters = plot("counters", "each axis' counter in its safety window (0: the low edge, 1: the high one)", "hours", "share of the window", names, [c.hours, ...share],
      { hlines: [{ value: 0, color: "#e63946" }, { value: 1, color: "#e63946" }] });
    counters.dataset.rows = String(c.hours.length);
    parts.push(counters);
  }
  return parts;
}

function eventsTable(events, clock) {
  if (!events.length) return el("p", { class: "muted", text: "no events" });
  return el("div", { class: "events" }, table(["wall time", clock, "kind", "message"],
    events.map((e) => [e.wall_time, e.hours !== undefined ? fmt(e.hours, 4) : fmt(e.at), e.kind, e.message])));
}

function renderHold(page) {
  const s = page.series;
  const settings = page.settings || {};
  const extras = {
    hlines: [{ value: settings.threshold ?? null, color: "#e63946" }, { value: settings.goal ?? null, color: "#2a9d8f" }],
    vmarks: page.recouplings.map((r) => ({ at: r.start_h, color: r.reached ? "#2a9d8f" : "#e63946" })),
    spans: page.dark,
  };
  const title = s.per_point > 1 ? `power (lowest and highest of every ${s.per_point} readings)` : "power";
  const power = plot("power", title, "hours", "efficiency", ["lowest", "highest"], [s.hours, s.low, s.high], extras, ["#1d3557", "#8ab6d6"]);
  power.dataset.readings = String(s.readings);
  const parts = [...header(page), holdNow(page), power,
    el("p", { class: "muted", text: "dashed: the threshold (red) and the goal (green); ticks at the top: re-couplings (green: reached the goal); grey: the laser off" }),
    ...traceSection(page),
    ...travelSection(page),
    el("h2", { text: `re-couplings (${page.recouplings.length})` }),
    table(["start (h)", "end (h)", "P before", "P after", "steps", "reached"],
      page.recouplings.slice(-20).reverse().map((r) => [fmt(r.start_h, 4), fmt(r.end_h, 4), r.start_power, r.end_power, r.steps, r.reached ? "yes" : "no"])),
    el("h2", { text: "events" }), eventsTable(page.events, "hours")];
  return parts;
}

function renderRun(page) {
  const ep = page.episodes;
  const parts = [...header(page), facts(Object.entries(page.summary || {}))];
  parts.push(plot("rates", `success and fail rates (last ${ep.window || 100} episodes)`, "step", "rate", ["success", "fail"], [ep.steps, ep.success, ep.fail], {}));
  parts.push(plot("return", "normalised return", "step", "return", ["normalised return"], [ep.steps, ep.normalized_return], {}));
  if (page.evaluations.length) {
    const ev = page.evaluations;
    parts.push(plot("evaluations", "evaluations", "step", "rate", ["p_goal", "p_fail"], [ev.map((e) => e.step), ev.map((e) => e.p_goal), ev.map((e) => e.p_fail)], {}));
  }
  if (page.evaluation_files && page.evaluation_files.length) parts.push(...evaluationResults(page, page.evaluation_files));
  if (page.learner && page.learner.steps && page.learner.steps.length) {
    parts.push(plot("learner", "the learner's gradient updates per table step", "step", "updates", ["updates"], [page.learner.steps, page.learner.updates], {}));
  }
  if (page.episode_rows) {
    parts.push(el("h2", { text: "episodes" }), table(["episode", "steps", "P start", "P end", "outcome"],
      page.episode_rows.slice(-30).reverse().map((r) => [r.episode, r.steps, r.start_power, r.end_power, r.outcome])));
  }
  parts.push(el("h2", { text: "events" }), eventsTable(page.events, "step"));
  return parts;
}

function filesList(page) {
  const figures = page.files.filter((n) => n.endsWith(".png"));
  const others = page.files.filter((n) => !n.endsWith(".png"));
  return [el("p", {}, ...others.flatMap((n) => [el("a", { href: fileUrl(page.id, n), target: "_blank", rel: "noopener", text: n }), " "])),
    ...figures.map((n) => el("img", { class: "figure", alt: n, src: fileUrl(page.id, n) }))];
}

function renderStudy(page) {
  const parts = [...header(page), el("h2", { text: "runs" }),
    table(["run", "status", "state"], page.runs.map((r) => [r.id ? entryLink(r.id, r.name) : r.name, r.status, r.state]))];
  parts.push(el("h2", { text: "report" }), ...filesList(page));
  if (page.report) parts.push(el("pre", { class: "report", text: page.report }));
  return parts;
}

function renderCommission(page) {
  const parts = [...header(page), el("h2", { text: "stages" }),
    table(["stage", "status", "table time (s)", "wall time (s)", "moves", "note"],
      page.stages.map((s) => [s.name, s.status, s.table_s, s.wall_s, s.moves, s.note]))];
  if (page.agents.length) parts.push(el("h2", { text: "agents" }), table(["run"], page.agents.map((a) => [entryLink(a.id, a.name)])));
  parts.push(el("h2", { text: "report and figures" }), ...filesList(page));
  return parts;
}

function evaluationResults(page, results) {
  // What `fibercouple evaluate` wrote: each result's headline figures, and its figure.
  return [el("h2", { text: "results of evaluate" }),
    el("div", { id: "evaluation-files" }, table(["protocol", "step", "goal", "tries / episodes", "reached", "1st episode", "p_goal", "p_fail", "median steps", "median s", "file"],
      results.slice().reverse().map((r) => [r.protocol, r.step, r.goal, r.tries ?? r.episodes, pct(r.reached), pct(r.first_episode_success), pct(r.p_goal), pct(r.p_fail), r.median_steps, r.median_seconds,
        el("a", { href: fileUrl(page.id, r.file), target: "_blank", rel: "noopener", text: r.file })]))),
    ...results.filter((r) => r.figure).slice(-3).map((r) => el("img", { class: "figure", alt: r.figure, src: fileUrl(page.id, r.figure) }))];
}

function renderEvaluations(page) {
  return [...header(page), ...evaluationResults(page, page.results)];
}

function renderCompare(page) {
  return [...header(page), el("div", { id: "contenders" }, table(["contender", "kind", "reached", "1st episode", "p_goal", "median steps", "median s", "deferred"],
    page.contenders.map((c) => [c.name, c.kind, pct(c.reached), pct(c.first_episode_success), pct(c.p_goal), c.median_steps, c.median_seconds, pct(c.deferred)]))),
    el("h2", { text: "files" }), ...filesList(page)];
}

const RENDER = { hold: renderHold, run: renderRun, episodes: renderRun, study: renderStudy, commission: renderCommission, compare: renderCompare, evaluations: renderEvaluations };

// -- routing and refreshing -------------------------------------------------------------------------------------
function route() {
  const hash = location.hash.replace(/^#/, "");
  return hash.startsWith("/entry/") ? { kind: "entry", id: decodeURIComponent(hash.slice(7)) } : { kind: "index" };
}

async function refresh() {
  const current = view;
  const started = performance.now();
  const url = current.route.kind === "entry" ? "/api/entry?id=" + encodeURIComponent(current.route.id) : "/api/entries";
  try {
    const response = await fetch(url, { credentials: "same-origin" });
    if (current !== view) return;
    if (!response.ok) throw new Error((await response.text()) || response.statusText);
    const tag = response.headers.get("ETag");
    if (tag === null || tag !== current.etag) {
      const data = await response.json();
      if (current !== view) return;
      const fetched = performance.now();
      current.etag = tag;
      if (current.route.kind === "index") renderIndex(data);
      else main.replaceChildren(...RENDER[data.kind](data).filter((n) => n !== null));
      document.title = current.route.kind === "index" ? "fibercouple" : `${data.name} · fibercouple`;
      // uPlot draws in a microtask: by the next animation frame the canvas holds the new data.
      requestAnimationFrame(() => {
        window.fibercoupleTimings.push({ route: current.route.kind, started, fetched, drawn: performance.now() });
        if (window.fibercoupleTimings.length > 200) window.fibercoupleTimings.shift();
      });
    }
    statusLine.dataset.state = "live";
    statusLine.textContent = "updated " + new Date().toLocaleTimeString();
  } catch (err) {
    statusLine.dataset.state = "error";
    statusLine.textContent = "cannot reach the server: " + err.message;
  }
  main.dataset.rendered = String(Number(main.dataset.rendered || 0) + 1);
  if (current === view) current.timer = setTimeout(refresh, REFRESH_MS);
}

function start() {
  if (view && view.timer) clearTimeout(view.timer);
  view = { route: route(), etag: null, plots: {}, holders: {}, timer: null };
  main.replaceChildren();
  refresh();
}

window.addEventListener("hashchange", start);
start();
