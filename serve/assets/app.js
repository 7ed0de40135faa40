// crosswatch dashboard: every number on the page comes from the JSON API
// (docs/dashboard.md); the page only draws. No framework, no build step.
"use strict";

const SVG = "http://www.w3.org/2000/svg";
const CLASSES = ["pedestrian", "cyclist", "vehicle", "heavy_vehicle"];
// The report's class colours (report/src/colour.rs), RGB.
const CLASS_COLOUR = {
  pedestrian: "#0072B2",
  cyclist: "#009E73",
  vehicle: "#D55E00",
  heavy_vehicle: "#CC79A7",
};
const LEVELS = ["none", "moderate", "high", "fatal_injury"];
const LEVEL_COLOUR = {
  none: "#4caf50",
  moderate: "#f2c200",
  high: "#f57c00",
  fatal_injury: "#d32f2f",
};

const state = { sites: [], versions: [], tab: "overview", encounterSort: "min_ttc_s", encounterOrder: "asc", encounterLimit: 100 };

const $ = (id) => document.getElementById(id);

// Runs `work` with the page marked busy (body[data-loading]) and shows its error.
async function busy(work) {
  document.body.dataset.loading = "true";
  status("loading…");
  try {
    await work();
    status("");
  } catch (err) {
    status(err.message, true);
  } finally {
    document.body.dataset.loading = "false";
  }
}

function el(tag, attrs = {}, ...children) {
  const e = tag.startsWith("svg:") ? document.createElementNS(SVG, tag.slice(4)) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v !== undefined && v !== null) e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

function fmt(v, digits = 2) {
  if (v === null || v === undefined) return "–";
  if (typeof v === "number") return Number.isInteger(v) ? v.toLocaleString("en") : v.toFixed(digits);
  return String(v);
}

function utc(t_s) {
  if (t_s === null || t_s === undefined) return "–";
  return new Date(t_s * 1000).toISOString().replace("T", " ").replace(/\.\d+Z$/, "Z").replace(".000Z", "Z");
}

function status(text, error = false) {
  const s = $("status");
  s.textContent = text;
  s.className = error ? "error" : "";
}

async function api(path, params = {}) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== "" && v !== null && v !== undefined) q.set(k, v);
  const url = q.toString() ? `${path}?${q}` : path;
  const r = await fetch(url, { credentials: "same-origin" });
  const body = await r.json().catch(() => ({ error: `${r.status} ${r.statusText}` }));
  if (!r.ok) throw new Error(body.error || `${r.status}`);
  return body;
}

function scope() {
  return {
    site: $("site").value,
    from: $("from").value,
    to: $("to").value,
    class: $("class").value,
    version: $("version").value,
  };
}

function table(node, columns, rows) {
  node.replaceChildren();
  const head = el("tr");
  for (const c of columns) {
    const th = el("th", { "data-key": c.key }, c.label);
    if (c.sort) th.classList.add("sort");
    head.append(th);
  }
  node.append(el("thead", {}, head));
  const body = el("tbody");
  for (const r of rows) {
    const tr = el("tr");
    for (const c of columns) {
      const v = c.value ? c.value(r) : r[c.key];
      const td = el("td", { "data-key": c.key }, v instanceof Node ? v : fmt(v, c.digits));
      tr.append(td);
    }
    body.append(tr);
  }
  node.append(body);
}

// ---- the map: metres to pixels, +y up ----

function projection(bounds, width, height, pad = 30) {
  const [x0, y0, x1, y1] = bounds;
  const s = Math.min((width - 2 * pad) / Math.max(x1 - x0, 1e-6), (height - 2 * pad) / Math.max(y1 - y0, 1e-6));
  const ox = pad + ((width - 2 * pad) - s * (x1 - x0)) / 2;
  const oy = pad + ((height - 2 * pad) - s * (y1 - y0)) / 2;
  return { s, px: (x) => ox + (x - x0) * s, py: (y) => height - (oy + (y - y0) * s) };
}

function extend(b, x, y) {
  b[0] = Math.min(b[0], x); b[1] = Math.min(b[1], y); b[2] = Math.max(b[2], x); b[3] = Math.max(b[3], y);
}

function heat(t) {
  // A perceptual ramp from dark blue to yellow (viridis-like stops).
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const u = Math.max(0, Math.min(1, t)) * (stops.length - 1);
  const i = Math.min(Math.floor(u), stops.length - 2), f = u - i;
  const c = stops[i].map((a, k) => Math.round(a + (stops[i + 1][k] - a) * f));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function axes(svg, p, bounds, width, height) {
  const [x0, y0, x1, y1] = bounds;
  const span = Math.max(x1 - x0, y1 - y0);
  const step = [1, 2, 5, 10, 20, 50, 100, 200, 500].find((s) => span / s <= 10) || 1000;
  const g = el("svg:g", { class: "axes" });
  for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
    g.append(el("svg:line", { x1: p.px(x), x2: p.px(x), y1: p.py(y0), y2: p.py(y1), class: "grid" }));
    g.append(el("svg:text", { x: p.px(x), y: height - 8, "text-anchor": "middle" }, `${x}`));
  }
  for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
    g.append(el("svg:line", { x1: p.px(x0), x2: p.px(x1), y1: p.py(y), y2: p.py(y), class: "grid" }));
    g.append(el("svg:text", { x: 4, y: p.py(y) + 4 }, `${y}`));
  }
  g.append(el("svg:text", { x: width - 6, y: height - 20, "text-anchor": "end" }, "x (m)"));
  g.append(el("svg:text", { x: 4, y: 14 }, "y (m)"));
  svg.append(g);
}

function drawMap(node, data, options) {
  const width = options.width || 760, height = options.height || 560;
  const b = [Infinity, Infinity, -Infinity, -Infinity];
  const c = data.cell_m || 1;
  for (const [cx, cy] of data.cells || []) { extend(b, cx * c, cy * c); extend(b, (cx + 1) * c, (cy + 1) * c); }
  for (const t of data.trajectories || []) for (const [x, y] of t.points) extend(b, x, y);
  for (const z of data.zones || []) for (const [x, y] of z.polygon) extend(b, x, y);
  for (const m of options.markers || []) extend(b, m.x, m.y);
  if (!Number.isFinite(b[0])) { node.replaceChildren(el("p", { class: "note" }, "Nothing to draw for this period.")); return; }
  const p = projection(b, width, height);
  const svg = el("svg:svg", { viewBox: `0 0 ${width} ${height}`, width, height, role: "img", class: options.backdrop ? "with-backdrop" : null });
  if (options.backdrop) {
    // A camera's frame from above, over the map's whole extent (transparent where
    // the camera does not see the ground).
    const [x0, y0] = [b[0] - (p.px(b[0]) - 0) / p.s, b[1] - (height - p.py(b[1])) / p.s];
    const [x1, y1] = [x0 + width / p.s, y0 + height / p.s];
    const r = (v) => v.toFixed(2);
    const q = new URLSearchParams({ site: $("site").value, camera: options.backdrop, x0: r(x0), y0: r(y0), x1: r(x1), y1: r(y1) });
    svg.append(el("svg:image", { href: `/api/backdrop?${q}`, x: p.px(Number(r(x0))), y: p.py(Number(r(y1))), width: (Number(r(x1)) - Number(r(x0))) * p.s, height: (Number(r(y1)) - Number(r(y0))) * p.s, preserveAspectRatio: "none", class: "backdrop" }));
  }
  axes(svg, p, b, width, height);
  if (options.heat && data.cells?.length) {
    const max = Math.max(...data.cells.map((r) => r[2]));
    const g = el("svg:g", { class: "cells" });
    for (const [cx, cy, users] of data.cells) {
      g.append(el("svg:rect", {
        x: p.px(cx * c), y: p.py((cy + 1) * c), width: Math.max(c * p.s, 0.5), height: Math.max(c * p.s, 0.5),
        fill: heat(users / max), "data-users": users,
      }));
    }
    svg.append(g);
  }
  if (options.zones) {
    const g = el("svg:g", { class: "zones" });
    for (const z of data.zones || []) {
      const pts = z.polygon.map(([x, y]) => `${p.px(x)},${p.py(y)}`).join(" ");
      g.append(el("svg:polygon", { points: pts, class: `zone ${z.kind}` }));
      const cx = z.polygon.reduce((a, q) => a + q[0], 0) / z.polygon.length;
      const cy = z.polygon.reduce((a, q) => a + q[1], 0) / z.polygon.length;
      g.append(el("svg:text", { x: p.px(cx), y: p.py(cy), "text-anchor": "middle", class: "label" }, z.name));
    }
    for (const l of data.count_lines || []) {
      g.append(el("svg:line", { x1: p.px(l.from[0]), y1: p.py(l.from[1]), x2: p.px(l.to[0]), y2: p.py(l.to[1]), class: "count-line" }));
      g.append(el("svg:text", { x: p.px(l.to[0]), y: p.py(l.to[1]) - 4, class: "label" }, l.name));
    }
    svg.append(g);
  }
  if (options.tracks) {
    const g = el("svg:g", { class: "tracks" });
    for (const t of data.trajectories || []) {
      const pts = t.points.map(([x, y]) => `${p.px(x).toFixed(1)},${p.py(y).toFixed(1)}`).join(" ");
      const line = el("svg:polyline", { points: pts, stroke: CLASS_COLOUR[t.class] || "#888", class: "track" });
      line.append(el("svg:title", {}, `${t.class} ${t.source_track_id ?? t.object_id}`));
      g.append(line);
    }
    svg.append(g);
  }
  for (const m of options.markers || []) {
    const dot = el("svg:circle", { cx: p.px(m.x), cy: p.py(m.y), r: 5, fill: m.colour, class: "marker" });
    dot.append(el("svg:title", {}, m.title));
    svg.append(dot);
  }
  node.replaceChildren(svg);
}

// ---- tabs ----

async function loadOverview() {
  const s = scope();
  const data = await api("/api/overview", s);
  state.overview = data;
  const users = data.cells.reduce((a, r) => a + r[2], 0);
  $("overview-summary").textContent = `${data.cells.length} cells, ${data.trajectories.length} trajectories drawn`;
  $("overview-summary").dataset.cells = data.cells.length;
  $("overview-summary").dataset.userDays = users;
  const chosen = $("backdrop").value;
  $("backdrop").replaceChildren(el("option", { value: "" }, "nothing"), ...data.cameras.map((c) => el("option", { value: c }, `camera ${c}`)));
  $("backdrop").value = data.cameras.includes(chosen) ? chosen : "";
  $("backdrop-row").hidden = !data.cameras.length;
  redrawOverview();
}

function redrawOverview() {
  if (!state.overview) return;
  drawMap($("map"), state.overview, { heat: $("show-heat").checked, tracks: $("show-tracks").checked, zones: $("show-zones").checked, backdrop: $("backdrop").value });
  const legend = $("map-legend");
  legend.replaceChildren(...CLASSES.map((c) => el("div", { class: "legend" }, el("span", { class: `swatch ${c}` }), c.replace("_", " "))));
}

function lineChart(node, series, xs, yLabel) {
  const width = 900, height = 320, left = 50, bottom = 40;
  const svg = el("svg:svg", { viewBox: `0 0 ${width} ${height}`, width, height, role: "img" });
  if (!xs.length) { node.replaceChildren(el("p", { class: "note" }, "No counts in this period.")); return; }
  const x0 = xs[0], x1 = xs[xs.length - 1] || x0 + 1;
  const yMax = Math.max(1, ...series.flatMap((s) => s.values));
  const px = (x) => left + ((x - x0) / Math.max(x1 - x0, 1)) * (width - left - 20);
  const py = (y) => height - bottom - (y / yMax) * (height - bottom - 20);
  for (let k = 0; k <= 4; k++) {
    const y = (yMax * k) / 4;
    svg.append(el("svg:line", { x1: left, x2: width - 20, y1: py(y), y2: py(y), class: "grid" }));
    svg.append(el("svg:text", { x: left - 6, y: py(y) + 4, "text-anchor": "end" }, fmt(Math.round(y))));
  }
  const ticks = Math.min(6, xs.length);
  for (let k = 0; k < ticks; k++) {
    const x = xs[Math.round((k * (xs.length - 1)) / Math.max(ticks - 1, 1))];
    svg.append(el("svg:text", { x: px(x), y: height - 12, "text-anchor": "middle" }, utc(x).slice(5, 16)));
  }
  svg.append(el("svg:text", { x: 8, y: 14 }, yLabel));
  for (const s of series) {
    const pts = xs.map((x, i) => `${px(x).toFixed(1)},${py(s.values[i]).toFixed(1)}`).join(" ");
    svg.append(el("svg:polyline", { points: pts, stroke: CLASS_COLOUR[s.name], class: "series", "data-class": s.name }));
    // Points too, so that a few intervals (or one) are visible.
    if (xs.length <= 200) {
      xs.forEach((x, i) => {
        const dot = el("svg:circle", { cx: px(x), cy: py(s.values[i]), r: 3, fill: CLASS_COLOUR[s.name] });
        dot.append(el("svg:title", {}, `${s.name} ${utc(x)}: ${s.values[i]} users`));
        svg.append(dot);
      });
    }
  }
  series.forEach((s, k) => {
    svg.append(el("svg:rect", { x: width - 150, y: 12 + k * 16, width: 12, height: 4, fill: CLASS_COLOUR[s.name] }));
    svg.append(el("svg:text", { x: width - 132, y: 17 + k * 16 }, s.name.replace("_", " ")));
  });
  node.replaceChildren(svg);
}

async function loadCounts() {
  const s = scope();
  const [counts, tmc] = await Promise.all([api("/api/counts", s), api("/api/tmc", s)]);
  const xs = [...new Set(counts.rows.map((r) => r.interval_start_s))].sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const classes = CLASSES.filter((c) => counts.rows.some((r) => r.class === c));
  const series = classes.map((c) => ({ name: c, values: xs.map(() => 0) }));
  const totals = {};
  for (const r of counts.rows) {
    series.find((x) => x.name === r.class).values[index.get(r.interval_start_s)] = r.users;
    totals[r.class] = totals[r.class] || { class: r.class, users: 0, observations: 0, peak: 0 };
    totals[r.class].users += r.users;
    totals[r.class].observations += r.observations;
    totals[r.class].peak = Math.max(totals[r.class].peak, r.users);
  }
  lineChart($("counts-chart"), series, xs, `users per ${fmt((counts.interval_s || 0) / 60)} min`);
  $("counts-summary").textContent = `${xs.length} intervals of ${fmt((counts.interval_s || 0) / 60)} min`;
  table($("counts-totals"), [
    { key: "class", label: "class" },
    { key: "users", label: "users (sum over intervals)" },
    { key: "peak", label: "busiest interval (users)" },
    { key: "observations", label: "observations" },
  ], CLASSES.filter((c) => totals[c]).map((c) => totals[c]));
  $("counts-csv").href = `/api/download/counts.csv?${new URLSearchParams(Object.entries(s).filter(([, v]) => v))}`;
  const t = $("tmc");
  if (!tmc.available) {
    t.replaceChildren(el("p", { class: "note" }, "No turning movements: derive with a site file (crosswatch derive --site SITE.toml)."));
  } else {
    const tbl = el("table", { class: "numbers", id: "tmc-table" });
    table(tbl, [
      { key: "approach", label: "approach" }, { key: "class", label: "class" },
      { key: "left", label: "left" }, { key: "through", label: "through" }, { key: "right", label: "right" },
      { key: "u_turn", label: "U-turn" }, { key: "total", label: "total" },
    ], tmc.rows);
    const peaks = el("table", { class: "numbers", id: "tmc-peaks" });
    table(peaks, [
      { key: "class", label: "class" },
      { key: "start_s", label: "peak hour from (UTC)", value: (r) => utc(r.start_s) },
      { key: "users", label: "users in it" },
    ], tmc.peak_hours);
    t.replaceChildren(tbl, el("h4", {}, "Peak hour"), peaks);
  }
}

async function loadSafety() {
  const s = scope();
  const [pyramid, conflicts] = await Promise.all([api("/api/pyramid", s), api("/api/conflicts", s)]);
  drawPyramid(pyramid.levels);
  await loadEncounters();
  const c = $("conflicts");
  if (!conflicts.available) {
    c.replaceChildren(el("p", { class: "note" }, "No conflicts: derive with a site file (crosswatch derive --site SITE.toml)."));
  } else {
    const tbl = el("table", { class: "numbers", id: "conflict-types" });
    table(tbl, [{ key: "type", label: "type" }, { key: "severity", label: "severity" }, { key: "conflicts", label: "conflicts" }], conflicts.by_type);
    c.replaceChildren(tbl);
  }
  const markers = (state.encounters?.rows || []).filter((r) => r.x_m !== null).map((r) => ({
    x: r.x_m, y: r.y_m, colour: LEVEL_COLOUR[r.level] || "#888",
    title: `${r.class_a}–${r.class_b} ${r.level} TTC ${fmt(r.min_ttc_s)} s`,
  }));
  for (const r of conflicts.rows || []) {
    markers.push({ x: r.x_m, y: r.y_m, colour: "#000", title: `${r.type} conflict (${r.severity})` });
  }
  drawMap($("conflict-map"), { cells: [], trajectories: [], zones: state.overview?.zones || [], count_lines: [] },
    { width: 460, height: 360, zones: true, markers });
}

function drawPyramid(levels) {
  const node = $("pyramid");
  const width = 420, rowH = 46;
  const max = Math.max(1, ...levels.map((l) => l.encounters));
  const svg = el("svg:svg", { viewBox: `0 0 ${width} ${rowH * 4 + 10}`, width, height: rowH * 4 + 10, role: "img" });
  [...levels].reverse().forEach((l, i) => {
    const w = 40 + ((width - 160) * l.encounters) / max;
    const g = el("svg:g", { "data-level": l.level, class: "level" });
    g.append(el("svg:rect", { x: (width - 120 - w) / 2, y: 5 + i * rowH, width: w, height: rowH - 8, fill: LEVEL_COLOUR[l.level] }));
    g.append(el("svg:text", { x: (width - 120) / 2, y: 5 + i * rowH + rowH / 2, "text-anchor": "middle", class: "n" }, fmt(l.encounters)));
    g.append(el("svg:text", { x: width - 110, y: 5 + i * rowH + rowH / 2, class: "label" }, l.level.replace("_", "/")));
    svg.append(g);
  });
  node.replaceChildren(svg);
  node.dataset.levels = JSON.stringify(Object.fromEntries(levels.map((l) => [l.level, l.encounters])));
}

// A button that shows the encounter's annotated frame, when its video is at hand.
function stillButton(r) {
  if (r.still_t_s === null || r.still_t_s === undefined) return "–";
  const b = el("button", { type: "button", class: "still" }, "view");
  b.addEventListener("click", () => showStill(r));
  return b;
}

function showStill(r) {
  const q = new URLSearchParams({ run_key: r.run_key_a, t_s: String(r.still_t_s), a: String(r.object_a), b: String(r.object_b), version: $("version").value });
  const img = $("still-img");
  img.alt = `video frame of the encounter of ${r.class_a} ${r.object_a} and ${r.class_b} ${r.object_b}`;
  img.dataset.pair = `${r.object_a}-${r.object_b}`;
  img.src = `/api/still?${q}`;
  const moment = r.min_ttc_t_s !== null ? "at the lowest TTC" : "at the closest approach";
  $("still-caption").textContent = `${utc(r.still_t_s)} (${moment}): ${r.class_a} ${r.source_track_id_a ?? r.object_a} and ${r.class_b} ${r.source_track_id_b ?? r.object_b}; TTC ${fmt(r.min_ttc_s)} s, PET ${fmt(r.pet_s)} s, closest ${fmt(r.min_distance_m)} m, level ${r.level ?? "–"}`;
  $("still").hidden = false;
  $("still").scrollIntoView({ block: "nearest" });
}

async function loadEncounters() {
  const s = { ...scope(), sort: state.encounterSort, order: state.encounterOrder, limit: state.encounterLimit };
  const e = await api("/api/encounters", s);
  state.encounters = e;
  $("encounters-count").textContent = `${fmt(e.rows.length)} of ${fmt(e.total)}`;
  $("encounters-count").dataset.total = e.total;
  const sortable = new Set(["first_t_s", "min_ttc_s", "pet_s", "min_distance_m", "max_severity", "duration_s", "level"]);
  const cols = [
    { key: "first_t_s", label: "time (UTC)", value: (r) => utc(r.first_t_s) },
    { key: "classes", label: "users", value: (r) => `${r.class_a} ${r.source_track_id_a ?? r.object_a} – ${r.class_b} ${r.source_track_id_b ?? r.object_b}` },
    { key: "min_ttc_s", label: "TTC (s)" },
    { key: "pet_s", label: "PET (s)" },
    { key: "min_distance_m", label: "closest (m)" },
    { key: "max_severity", label: "severity", digits: 3 },
    { key: "duration_s", label: "duration (s)", digits: 1 },
    { key: "level", label: "level" },
    { key: "place", label: "place (m)", value: (r) => (r.x_m === null ? "–" : `${fmt(r.x_m, 1)}, ${fmt(r.y_m, 1)}`) },
    { key: "still", label: "still", value: (r) => stillButton(r) },
  ].map((c) => ({ ...c, sort: sortable.has(c.key) }));
  table($("encounters"), cols, e.rows);
  for (const th of $("encounters").querySelectorAll("th.sort")) {
    if (th.dataset.key === state.encounterSort) th.classList.add(state.encounterOrder);
    th.addEventListener("click", () => {
      const key = th.dataset.key;
      state.encounterOrder = state.encounterSort === key && state.encounterOrder === "asc" ? "desc" : "asc";
      state.encounterSort = key;
      busy(loadEncounters);
    });
  }
  $("encounters-more").hidden = e.rows.length >= e.total;
  const csv = Object.entries(scope()).filter(([, v]) => v);
  $("encounters-csv").href = `/api/download/encounters.csv?${new URLSearchParams(csv)}`;
}

function versionOptions(select, versions, selected) {
  select.replaceChildren(...versions.map((v) => el("option", { value: v }, `v${v}`)));
  if (selected !== undefined) select.value = selected;
}

async function loadVersions() {
  const from = $("compare-from").value, to = $("compare-to").value;
  const node = $("compare");
  if (!from || !to) { node.replaceChildren(el("p", { class: "note" }, "Derive a second formula version to compare (crosswatch derive --set …).")); return; }
  const c = await api("/api/compare", { from_version: from, to_version: to, site: $("site").value, movers: 10 });
  const parts = [];
  const params = el("table", { class: "numbers", id: "compare-parameters" });
  table(params, [{ key: "key", label: "parameter" }, { key: "from", label: `v${from}` }, { key: "to", label: `v${to}` }], c.parameters);
  parts.push(el("h3", {}, "Parameters that differ"), c.parameters.length ? params : el("p", {}, "None: the two sets are equal."));
  const change = (id, title, rows) => {
    const t = el("table", { class: "numbers", id });
    table(t, [{ key: "name", label: title }, { key: "from", label: `v${from}` }, { key: "to", label: `v${to}` }, { key: "change", label: "change" }], rows);
    return t;
  };
  parts.push(el("h3", {}, "Risk pyramid (encounters per level)"), change("compare-encounter-levels", "level", c.encounter_levels));
  parts.push(el("h3", {}, "Conflicts by type"), c.conflicts.length ? change("compare-conflicts", "type / severity", c.conflicts) : el("p", { class: "note" }, "No conflicts in either version (site views need derive --site)."));
  parts.push(el("h3", {}, "Rows per view"), change("compare-rows", "view", c.rows));
  for (const m of c.movers) {
    const t = el("table", { class: "numbers" });
    table(t, [
      { key: "pair", label: "pair", value: (r) => `${r.class_a} ${r.object_a} – ${r.class_b} ${r.object_b}` },
      { key: "from", label: `v${from}` }, { key: "to", label: `v${to}` },
    ], m.top);
    parts.push(el("h3", {}, `Biggest movers: ${m.metric} (${m.changed} changed, ${m.appeared} appeared, ${m.disappeared} disappeared)`), t);
  }
  node.replaceChildren(...parts);
}

// POST /api/derive with the CSRF token /api/versions gave (only with --allow-derive).
async function deriveVersion() {
  const set = $("derive-set").value.split("\n").map((l) => l.trim()).filter((l) => l);
  const r = await fetch("/api/derive", {
    method: "POST",
    credentials: "same-origin",
    headers: { "Content-Type": "application/json", "X-CSRF-Token": state.csrf },
    body: JSON.stringify({ set, from_defaults: $("derive-defaults").checked, site: $("site").value }),
  });
  const body = await r.json().catch(() => ({ error: `${r.status} ${r.statusText}` }));
  if (!r.ok) throw new Error(body.error || `${r.status}`);
  const what = body.up_to_date ? "already derived" : `${body.partitions_derived} of ${body.partitions} partitions derived`;
  $("derive-result").textContent = `formula version ${body.formula_version}${body.new_formula_set ? " (new)" : ""}: ${what}`;
  $("derive-result").dataset.version = body.formula_version;
  const s = await api("/api/sites");
  state.versions = s.formula_versions;
  const keep = $("version").value;
  versionOptions($("version"), s.formula_versions, keep);
  versionOptions($("compare-from"), s.formula_versions, $("compare-from").value);
  versionOptions($("compare-to"), s.formula_versions, body.formula_version);
  await loadVersions();
}

async function loadData() {
  const r = await api("/api/runs");
  table($("runs"), [
    { key: "run_id", label: "run" }, { key: "kind", label: "kind" }, { key: "site", label: "site" }, { key: "camera", label: "camera" },
    { key: "first_t_s", label: "from (UTC)", value: (x) => utc(x.first_t_s) }, { key: "last_t_s", label: "to (UTC)", value: (x) => utc(x.last_t_s) },
    { key: "objects", label: "objects" }, { key: "frames", label: "frames" }, { key: "status", label: "outcome" },
    { key: "source_path", label: "source" },
  ], r.runs);
  table($("calibrations"), [
    { key: "calibration_id", label: "id" }, { key: "site", label: "site" }, { key: "camera", label: "camera" },
    { key: "version", label: "version" }, { key: "created_at", label: "created" },
  ], r.calibrations);
  const s = scope();
  const q = (extra) => new URLSearchParams(Object.entries({ ...s, ...extra }).filter(([, v]) => v));
  const links = [
    ["positions.parquet", "/api/download/positions.parquet", "every position (Parquet)"],
    ["encounters.parquet", "/api/download/encounters.parquet", "encounters, every formula version (Parquet)"],
    ["speeds.parquet", "/api/download/speeds.parquet", "speeds, every formula version (Parquet)"],
    ["counts.csv", `/api/download/counts.csv?${q({})}`, "counts of this site and period (CSV)"],
    ["encounters.csv", `/api/download/encounters.csv?${q({})}`, "encounters of this site and period (CSV)"],
    ["grid.geojson", `/api/download/grid.geojson?${new URLSearchParams({ site: s.site })}`, "occupancy cells (GeoJSON)"],
  ];
  $("downloads").replaceChildren(...links.map(([name, href, what]) => el("li", {}, el("a", { href, download: name }, name), ` — ${what}`)));
}

async function check() {
  $("health").textContent = "checking…";
  const h = await api("/api/health");
  $("health").textContent = h.ok
    ? `ok: ${h.segments} segments, ${h.derived_files} derived files, ${h.manifests} manifests verified`
    : `${h.problems.length} problems: ${h.problems.map((p) => `${p.path}: ${p.what}`).join("; ")}`;
  $("health").dataset.ok = h.ok;
}

const LOADERS = { overview: loadOverview, counts: loadCounts, safety: loadSafety, versions: loadVersions, data: loadData };

async function show(tab) {
  state.tab = LOADERS[tab] ? tab : "overview";
  for (const s of document.querySelectorAll("section.tab")) s.hidden = s.id !== state.tab;
  for (const a of document.querySelectorAll("#tabs a")) a.classList.toggle("active", a.dataset.tab === state.tab);
  const t0 = performance.now();
  await busy(async () => {
    if (state.tab === "safety" && !state.overview) state.overview = await api("/api/overview", { ...scope(), max_tracks: 0 });
    await LOADERS[state.tab]();
  });
  // How long the tab took to fetch and draw; the first since navigation started
  // (the bench reads both).
  document.body.dataset.renderMs = (performance.now() - t0).toFixed(1);
  if (!document.body.dataset.firstRenderMs) document.body.dataset.firstRenderMs = performance.now().toFixed(1);
}

async function start() {
  try {
    const s = await api("/api/sites");
    state.sites = s.sites;
    state.versions = s.formula_versions;
    if (!s.sites.length) { status("Nothing derived yet: run crosswatch derive, then reload.", true); document.body.dataset.loading = "false"; return; }
    $("site").replaceChildren(...s.sites.map((x) => el("option", { value: x.site }, x.site)));
    versionOptions($("version"), s.formula_versions, s.newest_version);
    versionOptions($("compare-from"), s.formula_versions, s.formula_versions[0]);
    versionOptions($("compare-to"), s.formula_versions, s.newest_version);
    const setPeriod = () => {
      const site = state.sites.find((x) => x.site === $("site").value);
      $("from").value = site.first_date; $("to").value = site.last_date;
      $("from").min = $("to").min = site.first_date; $("from").max = $("to").max = site.last_date;
    };
    setPeriod();
    $("site").addEventListener("change", () => { setPeriod(); state.overview = null; show(state.tab); });
    for (const id of ["from", "to", "class", "version"]) $(id).addEventListener("change", () => { state.overview = null; show(state.tab); });
    for (const id of ["show-heat", "show-tracks", "show-zones", "backdrop"]) $(id).addEventListener("change", redrawOverview);
    for (const id of ["compare-from", "compare-to"]) $(id).addEventListener("change", () => show("versions"));
    $("encounters-more").addEventListener("click", () => { state.encounterLimit += 100; busy(loadEncounters); });
    $("check").addEventListener("click", () => busy(check));
    const v = await api("/api/versions");
    if (v.derive.allowed) {
      state.csrf = v.derive.csrf_token;
      $("derive-form").hidden = false;
      $("derive-form").addEventListener("submit", (e) => { e.preventDefault(); busy(deriveVersion); });
    }
    $("refresh").addEventListener("click", () => { state.overview = null; show(state.tab); });
    window.addEventListener("hashchange", () => show(location.hash.slice(1)));
    await show(location.hash.slice(1) || "overview");
  } catch (err) {
    status(err.message, true);
    document.body.dataset.loading = "false";
  }
}

document.addEventListener("DOMContentLoaded", start);
