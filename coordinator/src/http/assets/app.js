// The strata dashboard: runs, a run's live curves, figures and files, a skill explorer, and
// a comparison of runs. Plain DOM and SVG; everything comes from the coordinator's JSON API.
"use strict";

const main = document.getElementById("main");
const status = document.getElementById("status");
// What the current page follows (an EventSource, a timer); closed when the page changes.
let cleanup = [];

// The curves a run page draws, with how to read each from a layer's columns.
const CURVES = [
  ["log_q", "log q (METRA: phi gain)"],
  ["intrinsic_reward", "intrinsic reward"],
  ["coverage", "coverage (cells)"],
  ["alpha", "alpha"],
  ["entropy", "entropy"],
  ["disc_loss", "discriminator loss"],
  ["critic_loss", "critic loss"],
  ["actor_loss", "actor loss"],
  ["policy_lag", "policy lag"],
  ["env_steps_per_s", "env steps/s"],
  ["dual_lambda", "METRA lambda"],
  ["phi_distance", "METRA |phi(s')-phi(s)|"],
];
const COLORS = ["#1d4fa8", "#c0392b", "#16a085", "#8e44ad", "#d35400", "#2c3e50", "#7f8c1d", "#e84393"];

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null) e.setAttribute(k, v);
  }
  for (const c of children.flat()) e.append(c instanceof Node ? c : String(c));
  return e;
}

function showError(where, err) {
  where.replaceChildren(el("p", { class: "error" }, err.message || String(err)));
}

// A JSON API call; an error reply becomes an exception carrying its message, and a missing
// token brings up the login form.
async function api(path, opts = {}) {
  const reply = await fetch(path, { credentials: "same-origin", ...opts });
  if (reply.status === 204) return null;
  const body = await reply.json().catch(() => ({}));
  if (!reply.ok) {
    if (reply.status === 401 && path !== "/api/login") login();
    const e = new Error(body.error ? `${body.error.code}: ${body.error.message}` : `HTTP ${reply.status}`);
    e.code = body.error && body.error.code;
    throw e;
  }
  return body;
}

const post = (path, body) => api(path, {
  method: "POST",
  headers: { "content-type": "application/json" },
  body: body === undefined ? undefined : JSON.stringify(body),
});

function login() {
  const token = el("input", { type: "password", id: "token", size: 40 });
  const msg = el("p");
  const form = el("form", {
    onsubmit: async (ev) => {
      ev.preventDefault();
      try { await post("/api/login", { token: token.value }); route(); } catch (e) { showError(msg, e); }
    },
  }, el("h2", {}, "This coordinator needs its token"), token, " ", el("button", { type: "submit" }, "Log in"), msg);
  main.replaceChildren(form);
}

const fmt = (v, digits = 3) => v === null || v === undefined ? "" :
  (Math.abs(v) >= 1000 || Number.isInteger(v) ? String(Math.round(v)) : Number(v).toPrecision(digits));

// ---- plotting -------------------------------------------------------------------------

// At most two points (the lowest and the highest) per horizontal pixel, so that 10,000
// epochs draw as fast as 100.
function decimate(xs, ys, x0, x1, width) {
  const out = [];
  if (xs.length <= 2 * width) {
    for (let i = 0; i < xs.length; i++) if (ys[i] !== null && Number.isFinite(ys[i])) out.push([xs[i], ys[i]]);
    return out;
  }
  const span = (x1 - x0) || 1;
  let bucket = -1, lo = null, hi = null;
  const flush = () => { if (lo) { if (lo[0] <= hi[0]) out.push(lo, hi); else out.push(hi, lo); } };
  for (let i = 0; i < xs.length; i++) {
    const y = ys[i];
    if (y === null || !Number.isFinite(y)) continue;
    const b = Math.floor((xs[i] - x0) / span * width);
    if (b !== bucket) { flush(); bucket = b; lo = hi = [xs[i], y]; continue; }
    if (y < lo[1]) lo = [xs[i], y];
    if (y > hi[1]) hi = [xs[i], y];
  }
  flush();
  return out;
}

// A tick label: 20k, 1.5M rather than 20000, 1500000.
function tickLabel(t) {
  const a = Math.abs(t);
  if (a >= 1e6) return `${Number((t / 1e6).toPrecision(3))}M`;
  if (a >= 1e4) return `${Number((t / 1e3).toPrecision(3))}k`;
  return fmt(t, 3);
}

function ticks(lo, hi, n = 4) {
  if (!(hi > lo)) return [lo];
  const step0 = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0);
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-12; t += step) out.push(t);
  return out;
}

// A W x H SVG element with `attrs`, and a function that adds a child to it.
function svgOf(W, H, attrs) {
  const ns = "http://www.w3.org/2000/svg";
  const svg = document.createElementNS(ns, "svg");
  for (const [k, v] of Object.entries({ width: W, height: H, ...attrs })) svg.setAttribute(k, v);
  const add = (tag, childAttrs, text) => {
    const e = document.createElementNS(ns, tag);
    for (const [k, v] of Object.entries(childAttrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    svg.append(e);
    return e;
  };
  return [svg, add];
}

// An SVG line plot of `series` ([{name, xs, ys, color}]).
function plot(title, series, xlabel = "env steps") {
  const W = 330, H = 190, L = 48, R = 18, T = 18, B = 28;
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (const s of series) {
    for (let i = 0; i < s.xs.length; i++) {
      const y = s.ys[i];
      if (y === null || !Number.isFinite(y)) continue;
      x0 = Math.min(x0, s.xs[i]); x1 = Math.max(x1, s.xs[i]);
      y0 = Math.min(y0, y); y1 = Math.max(y1, y);
    }
  }
  const [svg, add] = svgOf(W, H, { class: "plot", "data-title": title });
  add("text", { x: L, y: 12, class: "title" }, title);
  if (!Number.isFinite(x0)) {
    add("text", { x: L, y: H / 2 }, "no data yet");
    return svg;
  }
  if (y1 === y0) { y0 -= 1; y1 += 1; }
  if (x1 === x0) x1 = x0 + 1;
  const px = (x) => L + (x - x0) / (x1 - x0) * (W - L - R);
  const py = (y) => H - B - (y - y0) / (y1 - y0) * (H - T - B);
  add("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, stroke: "#999" });
  add("line", { x1: L, y1: T, x2: L, y2: H - B, stroke: "#999" });
  for (const t of ticks(y0, y1)) {
    add("line", { x1: L - 3, y1: py(t), x2: W - R, y2: py(t), stroke: "#eee" });
    add("text", { x: L - 5, y: py(t) + 3, "text-anchor": "end" }, tickLabel(t));
  }
  for (const t of ticks(x0, x1)) add("text", { x: px(t), y: H - B + 12, "text-anchor": "middle" }, tickLabel(t));
  add("text", { x: (L + W) / 2, y: H - 3, "text-anchor": "middle" }, xlabel);
  for (const s of series) {
    const pts = decimate(s.xs, s.ys, x0, x1, W - L - R);
    if (!pts.length) continue;
    const d = pts.map(([x, y], i) => `${i ? "L" : "M"}${px(x).toFixed(1)},${py(y).toFixed(1)}`).join("");
    add("path", { d, fill: "none", stroke: s.color, "stroke-width": 1.3, "data-points": s.xs.length });
    if (pts.length === 1) add("circle", { cx: px(pts[0][0]), cy: py(pts[0][1]), r: 2.5, fill: s.color });
  }
  return svg;
}

// A layer's columns with env steps per second added (steps of the epoch over its time).
function derived(cols) {
  const steps = cols.env_steps || [], time = cols.time_epoch_s || [];
  cols.env_steps_per_s = steps.map((s, i) => time[i] > 0 ? (s - (i ? steps[i - 1] : 0)) / time[i] : null);
  return cols;
}

function appendColumns(into, cols) {
  for (const [k, v] of Object.entries(cols)) (into[k] = into[k] || []).push(...v);
}

// ---- pages ----------------------------------------------------------------------------

function stateCell(s) { return el("span", { class: `state ${s}` }, s); }

async function runsPage() {
  const list = el("div");
  const startMsg = el("div");
  const name = el("input", { type: "text", id: "run-name", value: "nav2d", size: 24 });
  const actors = el("input", { type: "number", id: "run-actors", value: 0, min: 0, max: 16 });
  const config = el("textarea", { id: "run-config", rows: 10 });
  const overrides = el("textarea", { id: "run-overrides", rows: 2, placeholder: "one KEY=VALUE per line, e.g. train.epochs=20" });
  fetch("/api/configs/default", { credentials: "same-origin" }).then((r) => r.ok ? r.text() : "").then((t) => { if (!config.value) config.value = t; });
  const start = el("button", {
    id: "start-run",
    onclick: async () => {
      try {
        const run = await post("/api/runs", {
          name: name.value,
          config_toml: config.value,
          overrides: overrides.value.split("\n").map((l) => l.trim()).filter((l) => l),
          actors: Number(actors.value) || 0,
        });
        location.hash = `#/runs/${run.id}`;
      } catch (e) { showError(startMsg, e); }
    },
  }, "Start");
  main.replaceChildren(
    el("h2", {}, "Runs"), list,
    el("h2", {}, "Start a run"),
    el("div", { class: "card" },
      el("label", {}, "name ", name), el("label", {}, "actors (0: the coordinator's default) ", actors),
      el("p", {}, "config (TOML)"), config, el("p", {}, "overrides"), overrides, start, startMsg));
  const refresh = async () => {
    try {
      const { runs } = await api("/api/runs");
      const rows = runs.map((r) => {
        const live = ["PENDING", "RUNNING"].includes(r.state);
        const coverage = r.metrics && r.metrics.coverage !== null ? r.metrics.coverage :
          (r.summary ? r.summary.coverage : "");
        const actions = live
          ? el("button", { onclick: () => post(`/api/runs/${r.id}/stop`).then(refresh, (e) => showError(startMsg, e)) }, "Stop")
          : ["STOPPING"].includes(r.state) ? "" : el("button", {
            class: "danger",
            onclick: async () => {
              if (!confirm(`Delete run ${r.id} (${r.name}) from the registry?`)) return;
              try { await api(`/api/runs/${r.id}`, { method: "DELETE" }); refresh(); } catch (e) { showError(startMsg, e); }
            },
          }, "Delete");
        return el("tr", { "data-run": r.id },
          el("td", {}, el("a", { href: `#/runs/${r.id}` }, r.id)), el("td", {}, r.name),
          el("td", {}, stateCell(r.state)), el("td", { class: "num" }, `${r.layer}/${r.layers}`),
          el("td", { class: "num" }, `${r.epoch}/${r.epochs}`), el("td", { class: "num" }, coverage),
          el("td", { class: "num" }, fmt(r.env_steps_per_s)), el("td", {}, actions));
      });
      list.replaceChildren(runs.length ? el("table", { id: "runs" },
        el("tr", {}, ["id", "name", "state", "layer", "epoch", "coverage", "env steps/s", ""].map((h) => el("th", {}, h))),
        rows) : el("p", { class: "muted" }, "No runs yet."));
      status.textContent = "";
    } catch (e) { status.textContent = e.message; }
  };
  await refresh();
  const timer = setInterval(refresh, 2000);
  cleanup.push(() => clearInterval(timer));
}

async function runPage(id) {
  const detail = await api(`/api/runs/${id}`);
  const head = el("div");
  const curves = el("div");
  const events = el("tbody");
  const logs = el("pre", { id: "logs" });
  const layers = {}; // layer -> columns
  let run = detail.run;
  // Built once and updated in place, so that its button stays the same element.
  const title = el("span"), state = el("span", { class: "state" }), progress = el("span");
  const stop = el("button", { id: "stop-run", onclick: () => post(`/api/runs/${id}/stop`).catch((e) => showError(progress, e)) }, "Stop");
  head.append(el("h2", {}, title, " ", state), el("p", {}, progress), stop, " ",
    el("a", { href: `#/compare?runs=${id}` }, "compare"), " ",
    el("a", { href: `#/runs/${id}/explore`, id: "explore-link" }, "explore skills"));
  const drawHead = () => {
    title.textContent = `Run ${run.id}: ${run.name}`;
    state.textContent = run.state;
    state.className = `state ${run.state}`;
    progress.textContent = `layer ${run.layer}/${run.layers}, epoch ${run.epoch}/${run.epochs}, ` +
      `${run.env_steps} env steps (${fmt(run.env_steps_per_s)}/s), ${fmt(run.updates_per_s)} updates/s, ` +
      `policy lag ${run.policy_lag}${run.reason ? ` — ${run.reason}` : ""}`;
    stop.hidden = !["PENDING", "RUNNING"].includes(run.state);
  };
  let pending = false;
  const drawCurves = () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      const started = performance.now();
      const sections = Object.keys(layers).sort().map((k) => {
        const cols = derived(layers[k]);
        const plots = CURVES.filter(([c]) => (cols[c] || []).some((v) => v !== null))
          .map(([c, title]) => plot(title, [{ name: c, xs: cols.env_steps, ys: cols[c], color: COLORS[0] }]));
        return el("div", { "data-layer": k }, el("h2", {}, `Layer ${k}: ${cols.epoch.length} epochs`), el("div", { class: "grid" }, plots));
      });
      curves.replaceChildren(...sections);
      curves.dataset.drawMs = (performance.now() - started).toFixed(1);
    });
  };
  const files = detail.layers.map((l) => el("div", { class: "card" },
    el("h2", {}, `Layer ${l.layer}`),
    el("div", { class: "figures" }, l.figures.map((f) => el("img", { src: `/api/runs/${id}/layers/${l.layer}/figures/${f}`, alt: f, title: f }))),
    (l.skill_frames || []).length ? el("div", { class: "frames" }, el("p", {}, "rendered skills"),
      l.skill_frames.map((f) => el("img", { src: `/api/runs/${id}/layers/${l.layer}/figures/skills/${f}`, alt: f, title: f }))) : "",
    l.checkpoints.length ? el("table", {}, el("tr", {}, el("th", {}, "checkpoint"), el("th", {}, "checksums")),
      l.checkpoints.map((c) => el("tr", {}, el("td", {}, `epoch ${c.epoch}${c.latest ? " (latest)" : ""}`),
        el("td", {}, c.checksums ? Object.entries(c.checksums).map(([f, s]) => `${f} ${s}`).join(", ") : "")))) : ""));
  const frozen = run.frozen.length ? el("table", {}, el("tr", {}, ["frozen layer", "checksum", "bytes", "version", "coverage"].map((h) => el("th", {}, h))),
    run.frozen.map((f) => el("tr", {}, el("td", {}, f.layer), el("td", {}, f.checksum), el("td", { class: "num" }, f.bytes),
      el("td", { class: "num" }, f.version), el("td", { class: "num" }, f.summary ? `${f.summary.coverage} (random ${f.summary.random_coverage})` : "")))) : "";
  main.replaceChildren(head, curves,
    el("h2", {}, "Figures and checkpoints"), el("div", { class: "row" }, files), frozen,
    el("h2", {}, "Events"), el("table", {}, el("tr", {}, ["#", "time", "kind", "detail"].map((h) => el("th", {}, h))), events),
    el("h2", {}, "Logs (tail)"), logs,
    el("h2", {}, "Config"), el("pre", {}, detail.config),
    el("h2", {}, "Provenance"), el("pre", {}, detail.provenance ? JSON.stringify(detail.provenance, null, 2) : "not recorded"));
  drawHead();
  drawCurves();
  const source = new EventSource(`/api/runs/${id}/stream`);
  source.addEventListener("run", (e) => { run = JSON.parse(e.data); drawHead(); });
  source.addEventListener("metrics", (e) => {
    const m = JSON.parse(e.data);
    appendColumns(layers[m.layer] = layers[m.layer] || {}, m.columns);
    drawCurves();
  });
  source.addEventListener("event", (e) => {
    const ev = JSON.parse(e.data);
    events.prepend(el("tr", {}, el("td", {}, ev.number), el("td", {}, new Date(ev.at * 1000).toLocaleTimeString()),
      el("td", {}, ev.kind), el("td", {}, ev.detail)));
  });
  source.addEventListener("end", () => source.close());
  source.addEventListener("error", () => { if (source.readyState === EventSource.CLOSED) status.textContent = "stream closed"; });
  const tail = () => api(`/api/runs/${id}/logs?tail=4096`)
    .then(({ logs: ls }) => { logs.textContent = ls.map((l) => `== ${l.path}\n${l.text}`).join("\n"); })
    .catch(() => null);
  tail();
  const timer = setInterval(tail, 5000);
  cleanup.push(() => source.close(), () => clearInterval(timer));
}

// ---- the skill explorer ---------------------------------------------------------------

// An SVG of skill paths (the first two coordinates of each point): the latest in colour,
// the earlier ones grey, the start a dot.
function pathPlot(paths, part, bounds, walls) {
  const W = 420, H = 420, P = 24;
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  const take = (x, y) => { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); };
  for (const p of paths) for (const [x, y] of p) take(x, y);
  // The environment's box, when it has one: every path in the same frame.
  if (bounds && bounds.length >= 2) { take(bounds[0][0], bounds[1][0]); take(bounds[0][1], bounds[1][1]); }
  const span = Math.max(x1 - x0, y1 - y0, 1e-3);
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const px = (x) => P + ((x - cx) / span + 0.5) * (W - 2 * P);
  const py = (y) => H - P - ((y - cy) / span + 0.5) * (H - 2 * P);
  const [svg, add] = svgOf(W, H, { id: "skill-path" });
  add("rect", { x: 0, y: 0, width: W, height: H, fill: "#fafafa", stroke: "#ddd" });
  add("text", { x: P, y: 14, class: "title" }, `${part.join("+")}: ${tickLabel(span)} across`);
  if (bounds && bounds.length >= 2) {
    add("rect", { x: px(bounds[0][0]), y: py(bounds[1][1]), width: px(bounds[0][1]) - px(bounds[0][0]),
      height: py(bounds[1][0]) - py(bounds[1][1]), fill: "none", stroke: "#888" });
  }
  for (const [wx0, wy0, wx1, wy1] of walls || []) {
    add("line", { x1: px(wx0), y1: py(wy0), x2: px(wx1), y2: py(wy1), stroke: "#1d2330", "stroke-width": 3 });
  }
  paths.forEach((p, i) => {
    const latest = i === paths.length - 1;
    const d = p.map(([x, y], j) => `${j ? "L" : "M"}${px(x).toFixed(1)},${py(y).toFixed(1)}`).join("");
    const line = add("path", { d, fill: "none", stroke: latest ? COLORS[1] : "#bbb", "stroke-width": latest ? 2 : 1 });
    if (latest) {
      line.setAttribute("class", "latest");
      // The path's points exactly, for anyone (a test) comparing it with `strata eval rollout`.
      line.setAttribute("data-path", JSON.stringify(p));
      add("circle", { cx: px(p[0][0]), cy: py(p[0][1]), r: 4, fill: COLORS[0] });
    }
  });
  return svg;
}

async function explorePage(id, query) {
  const detail = await api(`/api/runs/${id}`);
  const frozen = detail.run.frozen.map((f) => f.layer);
  const msg = el("div", { id: "explore-message" });
  const layer = el("select", { id: "explore-layer" }, frozen.map((k) => el("option", { value: k }, `layer ${k}`)));
  const named = query.get("layer");
  if (named) layer.value = named;
  const zText = el("input", { type: "text", id: "explore-z", size: 40 });
  const start = el("input", { type: "text", id: "explore-start", size: 40, placeholder: "the run's evaluation start" });
  const sliders = el("div", { id: "explore-sliders" });
  const out = el("div", { id: "explore-out" });
  const frames = el("div", { id: "explore-frames" });
  const paths = [];
  let player = null;
  // Typing z moves the sliders that can show it.
  zText.addEventListener("input", () => {
    const z = zText.value.split(",").map(Number);
    sliders.querySelectorAll("input[type=range]").forEach((s, i) => { if (Number.isFinite(z[i])) s.value = z[i]; });
  });
  const setSliders = () => {
    const info = detail.layers.find((l) => String(l.layer) === layer.value);
    const skills = info && info.skills ? info.skills : { kind: "continuous", dim: 2 };
    const discrete = skills.kind === "discrete";
    const values = Array.from({ length: skills.dim }, (_, i) => discrete ? (i ? 0 : 1) : (i ? 0 : 0.5));
    zText.value = values.join(",");
    sliders.replaceChildren(...values.map((v, i) => {
      const s = el("input", { type: "range", min: discrete ? 0 : -1, max: 1, step: discrete ? 1 : 0.05, value: v, "data-dim": i });
      s.addEventListener("input", () => {
        const z = zText.value.split(",");
        if (discrete) { z.fill("0"); z[i] = "1"; } else z[i] = s.value;
        zText.value = z.join(",");
      });
      return el("label", {}, `z${i} `, s);
    }));
  };
  const rollout = async () => {
    msg.replaceChildren();
    const q = new URLSearchParams({ layer: layer.value, z: zText.value.trim(), frames: 16 });
    if (start.value.trim()) q.set("start", start.value.trim());
    try {
      out.dataset.state = "rolling";
      const r = await api(`/api/runs/${id}/rollout?${q}`);
      paths.push(r.path);
      if (paths.length > 8) paths.shift();
      out.replaceChildren(pathPlot(paths, r.part, r.bounds, r.walls),
        el("p", { class: "muted" }, `layer ${r.layer}, z = (${r.z.map((v) => fmt(v)).join(", ")}), ${r.path.length - 1} base steps`));
      if (player) clearInterval(player);
      if (r.frames.length) {
        const img = el("img", { id: "explore-frame", src: r.frames[0], width: 320, height: 240 });
        const caption = el("p", { class: "muted" });
        let i = 0;
        const show = () => { img.src = r.frames[i]; caption.textContent = `base step ${r.frame_steps[i]}`; i = (i + 1) % r.frames.length; };
        show();
        player = setInterval(show, 250);
        frames.replaceChildren(img, caption);
      } else frames.replaceChildren();
      out.dataset.state = "done";
    } catch (e) {
      out.dataset.state = "error";
      showError(msg, e);
    }
  };
  cleanup.push(() => { if (player) clearInterval(player); });
  layer.addEventListener("change", setSliders);
  setSliders();
  // A link can name the skill (`#/runs/ID/explore?layer=K&z=a,b&start=..`): it rolls out at once.
  if (query.get("start")) start.value = query.get("start");
  if (named && layer.value !== named) {
    showError(msg, new Error(`layer ${named} is not a frozen layer of run ${id} (frozen: ${frozen.join(", ") || "none yet"})`));
  } else if (query.get("z")) {
    zText.value = query.get("z");
    zText.dispatchEvent(new Event("input"));
    rollout();
  }
  main.replaceChildren(
    el("h2", {}, el("a", { href: `#/runs/${id}` }, `Run ${id}: ${detail.run.name}`), ": skill explorer"),
    frozen.length ? el("div", { class: "card" },
      el("p", {}, el("label", {}, "layer ", layer), " ", el("label", {}, "z ", zText)), sliders,
      el("p", {}, el("label", {}, "start state ", start)),
      el("button", { id: "explore-go", onclick: rollout }, "Roll out"), msg)
      : el("p", { class: "muted" }, "No layer of this run is frozen yet: the explorer rolls out finished layers."),
    el("div", { class: "row" }, out, frames));
}

async function comparePage(query) {
  const { runs } = await api("/api/runs");
  const chosen = new Set((query.get("runs") || "").split(",").filter((s) => s).map(Number));
  const metric = el("select", { id: "metric" }, CURVES.map(([c, t]) => el("option", { value: c }, t)));
  metric.value = query.get("metric") || "log_q";
  const layer = el("input", { type: "number", id: "layer", value: query.get("layer") || 1, min: 1 });
  const boxes = runs.map((r) => {
    const b = el("input", { type: "checkbox", value: r.id });
    b.checked = chosen.has(r.id);
    return el("label", {}, b, ` ${r.id} ${r.name}`);
  });
  const out = el("div");
  const draw = async () => {
    const ids = boxes.map((l) => l.querySelector("input")).filter((b) => b.checked).map((b) => b.value);
    history.replaceState(null, "", `#/compare?runs=${ids.join(",")}&metric=${metric.value}&layer=${layer.value}`);
    try {
      const series = await Promise.all(ids.map(async (rid, i) => {
        const m = await api(`/api/runs/${rid}/metrics?layer=${layer.value}`);
        const cols = derived(m.columns);
        return { name: `run ${rid}`, xs: cols.env_steps, ys: cols[metric.value], color: COLORS[i % COLORS.length] };
      }));
      const legend = el("div", { class: "legend" }, series.map((s) => {
        const swatch = el("i");
        swatch.style.background = s.color;
        return el("span", {}, swatch, s.name);
      }));
      const big = plot(metric.options[metric.selectedIndex].text, series);
      big.setAttribute("viewBox", "0 0 330 190");
      big.setAttribute("width", 660); big.setAttribute("height", 380);
      out.replaceChildren(legend, big);
    } catch (e) { showError(out, e); }
  };
  for (const b of boxes) b.addEventListener("change", draw);
  metric.addEventListener("change", draw);
  layer.addEventListener("change", draw);
  main.replaceChildren(el("h2", {}, "Compare runs"), el("div", { class: "card" }, boxes),
    el("p", {}, el("label", {}, "metric ", metric), el("label", {}, "layer ", layer)), out);
  draw();
}

async function route() {
  for (const c of cleanup) c();
  cleanup = [];
  const [path, q] = (location.hash.slice(1) || "/").split("?");
  const query = new URLSearchParams(q || "");
  const parts = path.split("/").filter((p) => p);
  try {
    if (parts[0] === "runs" && parts[1] && parts[2] === "explore") await explorePage(parts[1], query);
    else if (parts[0] === "runs" && parts[1]) await runPage(parts[1]);
    else if (parts[0] === "compare") await comparePage(query);
    else await runsPage();
  } catch (e) {
    if (e.code !== "UNAUTHENTICATED") showError(main, e);
  }
}

window.addEventListener("hashchange", route);
route();
