// The viewer page (`animgan view`): the clip table (filters, search, sort, paging over the
// server's DuckDB queries), the 3D player for one clip or several together, the retargeting
// review (the source skeleton over or beside the canonical one, the bone-direction error plotted
// under the player), lineage links, and the runs tab (curves, figures, generated clips).
// The charts are chart.js; the rest is one page's state and wiring.
import { lineChart } from "/static/chart.js";
import { Player } from "/static/player.js";

const $ = (id) => document.getElementById(id);
const COLUMNS = [
  // [key, header, sort key or null]
  ["pick", "", null],
  ["label", "Label", "label"],
  ["style", "Style", "style"],
  ["subject", "Subject", "subject"],
  ["split", "Split", "split"],
  ["kind", "Kind", "kind"],
  ["duration", "Dur.", "duration"],
  ["source_path", "File", "source_path"],
];
const CURVE_COLOURS = ["#2563eb", "#dc2626", "#16a34a", "#d97706", "#7c3aed", "#0891b2"];

const state = {
  info: null,
  sort: "source_path",
  order: "asc",
  page: 0,
  size: 50,
  total: 0,
  rows: [],
  current: null, // details of the clip on the stage
  stageIds: [], // the clips on the stage (or on their way to it)
  picked: new Map(), // seq_id -> its table row, for "play together"
  mode: "clip", // clip | review | together
  layout: "overlay",
  review: null,
  run: null,
};
window.viewer = { state, overlayError: () => overlayError() }; // tests and curious users look in here

function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

function fmtS(s) {
  return s == null ? "–" : s < 60 ? s.toFixed(1) + " s" : `${Math.floor(s / 60)}:${String(Math.round(s % 60)).padStart(2, "0")}`;
}

let generation = null; // the data set generation the page loaded (the server serves the newest)

async function api(url, options) {
  const r = await fetch(url, options);
  const gen = r.headers.get("X-Animgan-Generation");
  if (gen) {
    if (generation && gen !== generation) {
      notice("The data set was rebuilt: the server now serves the new one. Reload the page for its filters and counts.");
    }
    generation = gen;
  }
  const body = await r.json().catch(() => ({}));
  if (!r.ok) {
    const e = new Error(body.detail || body.error || r.statusText);
    e.status = r.status;
    e.body = body;
    throw e;
  }
  return body;
}

function notice(text) {
  const n = $("notice");
  n.hidden = !text;
  n.textContent = text || "";
}

// ------------------------------------------------------------------------------------ table
function buildFilters(info) {
  const box = $("facets");
  for (const col of info.filters) {
    const values = info.facets[col] || [];
    if (values.length < 2 && col !== "kind") continue; // one value: nothing to choose
    const sel = document.createElement("select");
    sel.name = col;
    sel.dataset.filter = col;
    sel.title = col;
    sel.innerHTML = `<option value="*">${esc(col)}: all</option>` + values.map(([v, n]) => `<option value="${esc(v)}">${esc(v === "" ? "(none)" : v)} (${n})</option>`).join("");
    box.appendChild(sel);
  }
}

// The counts under the other filters (the server's /api/facets): "walk (30)" is what picking walk
// shows now; "all" is every row the other filters leave.
function updateFacets(facets) {
  for (const sel of document.querySelectorAll("#facets select")) {
    const counts = new Map(facets[sel.dataset.filter] || []);
    let all = 0;
    for (const n of counts.values()) all += n;
    for (const o of sel.options) {
      const n = o.value === "*" ? all : counts.get(o.value) || 0;
      const name = o.value === "*" ? `${sel.dataset.filter}: all` : o.value === "" ? "(none)" : o.value;
      o.textContent = `${name} (${n})`;
      o.dataset.count = String(n);
    }
  }
}

function queryString() {
  const p = new URLSearchParams();
  const q = $("search").value.trim();
  if (q) p.set("q", q);
  for (const sel of document.querySelectorAll("#facets select")) if (sel.value !== "*") p.append(sel.dataset.filter, sel.value);
  if ($("min-s").value !== "") p.set("min_s", $("min-s").value);
  if ($("max-s").value !== "") p.set("max_s", $("max-s").value);
  p.set("sort", state.sort);
  p.set("order", state.order);
  p.set("page", state.page);
  p.set("size", state.size);
  return p.toString();
}

let querySerial = 0;
// `refilter`: the filters or the search changed (not the page or the order): the facet counts
// are asked again and the stage follows the new rows.
async function loadTable({ refilter = false } = {}) {
  const serial = ++querySerial; // a slow answer to an older query is dropped
  const t0 = performance.now();
  const query = queryString();
  const has = new URLSearchParams(state.stageIds.map((id) => ["has", id])).toString();
  let page, facets;
  try {
    [page, facets] = await Promise.all([
      api("/api/clips?" + query + (has ? "&" + has : "")),
      refilter ? api("/api/facets?" + query) : null,
    ]);
  } catch (e) {
    notice("table: " + e.message);
    return;
  }
  if (serial !== querySerial) return;
  state.total = page.total;
  state.rows = page.rows;
  renderTable();
  if (facets) updateFacets(facets);
  if (refilter) followFilters(page);
  const first = page.total ? page.page * page.size + 1 : 0;
  $("page-line").textContent = `${first.toLocaleString()}–${(page.page * page.size + page.rows.length).toLocaleString()} of ${page.total.toLocaleString()} · ${Math.round(performance.now() - t0)} ms`;
  $("prev").disabled = page.page === 0;
  $("next").disabled = (page.page + 1) * page.size >= page.total;
  document.body.dataset.tableLoaded = String(serial);
}

function renderHead() {
  $("table-head").innerHTML = COLUMNS.map(([k, h, s]) => {
    if (!s) return `<th class="c-${k}"></th>`;
    const arrow = state.sort === s ? (state.order === "asc" ? " ▲" : " ▼") : "";
    return `<th class="c-${k} sortable${state.sort === s ? " sorted" : ""}" data-sort="${s}">${h}${arrow}</th>`;
  }).join("");
}

function cell(row, k) {
  switch (k) {
    case "pick":
      return `<input type="checkbox" class="pick" ${state.picked.has(row.seq_id) ? "checked" : ""} title="play together">`;
    case "kind":
      return `<span class="pill kind-${esc(row.kind)}">${esc(row.kind)}</span>${row.operator ? `<div class="muted small">${esc(row.operator)}</div>` : ""}`;
    case "split":
      return `<span class="pill split-${esc(row.split)}">${esc(row.split)}</span>`;
    case "duration":
      return fmtS(row.duration);
    case "source_path": {
      // the file's name (what tells one take from the next); its folders are in the tooltip
      const caption = row.text && row.text.length ? `<div class="caption">${esc(row.text[0])}</div>` : "";
      return `<div class="path" title="${esc(row.source_path)} (${esc(row.source)}, ${esc(row.dataset)})">${esc(fileName(row.source_path))}</div>${caption}`;
    }
    default:
      return row[k] == null ? '<span class="muted">–</span>' : esc(row[k]);
  }
}

function fileName(path) {
  return String(path ?? "").split(/[\\/]/).pop();
}

function renderTable() {
  renderHead();
  const body = $("table-body");
  body.innerHTML = state.rows
    .map((r) => `<tr data-id="${esc(r.seq_id)}" class="${state.stageIds.includes(r.seq_id) ? "current" : ""}">${COLUMNS.map(([k]) => `<td class="c-${k}">${cell(r, k)}</td>`).join("")}</tr>`)
    .join("");
  $("table-empty").hidden = state.rows.length > 0;
}

function updatePicked() {
  const n = state.picked.size;
  $("picked-line").textContent = n ? `${n} picked` : "";
  $("play-together").disabled = n < 1;
  $("clear-picked").hidden = n === 0;
}

// ----------------------------------------------------------------------------------- stage
let player = null;
function stagePlayer() {
  if (!player) {
    // a 5 fps clip is drawn between its frames (the Smooth button turns it off): see player.js
    player = new Player($("player"), { layout: "side", height: 380, interpolate: "auto" });
    player.onTime(() => drawErrors());
    window.viewer.player = player;
  }
  return player;
}

function setStage(title, clips, layout) {
  $("stage-title").textContent = title;
  const p = stagePlayer();
  p.layout = layout;
  p.setClips(clips);
  p.play();
}

// Each new stage request supersedes the one before: a slow answer for an older pick is dropped,
// so the stage and the details always show the last clip asked for.
let stageSerial = 0;

function markRows() {
  for (const tr of document.querySelectorAll("#table-body tr")) tr.classList.toggle("current", state.stageIds.includes(tr.dataset.id));
}

async function selectClip(seqId, { review = false } = {}) {
  const serial = ++stageSerial;
  state.stageIds = [seqId];
  markRows();
  let d;
  try {
    d = await api(`/api/clip/${encodeURIComponent(seqId)}`);
  } catch (e) {
    notice(`clip ${seqId}: ${e.message}`);
    return;
  }
  if (serial !== stageSerial) return;
  notice("");
  state.current = d;
  history.replaceState(null, "", "#clip=" + encodeURIComponent(seqId));
  renderDetails(d);
  updateGenRef();
  if (review && d.reviewable) return showReview(d, serial);
  showClip(d, serial);
}

// After the filters change the stage shows clips of the filtered set: the clip on it stays while
// the filters keep it (anywhere in the rows, not only on this page), else the first row takes
// its place, and with no row left the stage is cleared.  Clips played together stay while the
// filters keep any of them (they were picked by hand, across filters).
function followFilters(page) {
  if (state.stageIds.length && page.has.length) return;
  if (page.rows.length) selectClip(page.rows[0].seq_id, { review: state.mode === "review" });
  else clearStage();
}

function clearStage() {
  ++stageSerial;
  state.current = state.review = null;
  state.stageIds = [];
  if (state.mode === "together") state.mode = "clip";
  $("review").hidden = $("review-problem").hidden = $("review-modes").hidden = true;
  setStage("No clip matches these filters", [], "side");
  $("details").innerHTML = '<p class="muted">No clip matches these filters.</p>';
  history.replaceState(null, "", location.pathname + location.search);
  markRows();
  updateGenRef();
  document.body.dataset.stage = "empty";
}

async function showClip(d, serial = ++stageSerial) {
  state.mode = "clip";
  state.stageIds = [d.seq_id];
  $("review").hidden = $("review-problem").hidden = $("review-modes").hidden = true;
  const clip = await api(`/api/clip/${encodeURIComponent(d.seq_id)}/motion`);
  if (serial !== stageSerial) return;
  setStage(d.title, [clip], "side");
  document.body.dataset.stage = "clip:" + d.seq_id;
}

async function showReview(d, serial = ++stageSerial) {
  state.mode = "review";
  state.stageIds = [d.seq_id];
  $("review-problem").hidden = true;
  let r;
  try {
    r = await api(`/api/clip/${encodeURIComponent(d.seq_id)}/review`);
    if (serial !== stageSerial) return;
  } catch (e) {
    if (serial !== stageSerial) return;
    $("review").hidden = $("review-modes").hidden = true;
    const box = $("review-problem");
    box.hidden = false;
    box.innerHTML = `<strong>No retargeting review${e.body && e.body.kind ? ` (source ${esc(e.body.kind)})` : ""}.</strong> ${esc(e.message)}`;
    state.review = null;
    const clip = await api(`/api/clip/${encodeURIComponent(d.seq_id)}/motion`).catch(() => null);
    if (serial !== stageSerial) return;
    if (clip) setStage(d.title, [clip], "side"); // the clip picked, even without its source beside it
    document.body.dataset.stage = "review-refused:" + d.seq_id;
    return;
  }
  state.review = r;
  $("review").hidden = $("review-modes").hidden = false;
  for (const b of document.querySelectorAll("#review-modes button")) b.classList.toggle("active", b.dataset.layout === state.layout);
  setStage(`Retargeting review · ${d.title}`, [r.canonical, r.source], state.layout);
  renderReview(r);
  document.body.dataset.stage = "review:" + d.seq_id;
}

async function playTogether() {
  const serial = ++stageSerial;
  const ids = [...state.picked.keys()].slice(0, 8);
  const p = new URLSearchParams();
  ids.forEach((i) => p.append("id", i));
  let clips;
  try {
    clips = await api("/api/motion?" + p.toString());
  } catch (e) {
    notice(e.message);
    return;
  }
  if (serial !== stageSerial) return;
  state.mode = "together";
  state.current = state.review = null; // the details show the clips played, not one picked earlier
  state.stageIds = ids;
  markRows();
  updateGenRef();
  history.replaceState(null, "", location.pathname + location.search);
  $("review").hidden = $("review-problem").hidden = $("review-modes").hidden = true;
  setStage(`${clips.length} clips together`, clips, "side");
  renderTogether(ids, clips);
  document.body.dataset.stage = "together:" + ids.length;
}

// The details of clips played together: each one, left to right, a click away from playing alone.
function renderTogether(ids, clips) {
  const items = ids.map((id, i) => {
    const r = state.picked.get(id) || {};
    const facts = [r.split, r.kind, fmtS(r.duration), r.source_path ? fileName(r.source_path) : ""].filter(Boolean).map(esc).join(" · ");
    return `<li data-together="${esc(id)}"><a href="#clip=${esc(id)}" data-goto="${esc(id)}">${esc(clips[i] ? clips[i].title : id)}</a> <span class="muted small">${facts}</span></li>`;
  });
  $("details").innerHTML = `<div class="muted">Playing together, left to right:</div><ol class="together">${items.join("")}</ol>`;
}

function chip(c) {
  if (c.missing) return `<span class="chip missing" title="not in this build">${esc(c.seq_id.slice(0, 10))} (not in this build)</span>`;
  const what = [c.label, c.style].filter(Boolean).join(" / ") || c.seq_id.slice(0, 8);
  return `<a href="#clip=${esc(c.seq_id)}" class="chip kind-${esc(c.kind)}" data-goto="${esc(c.seq_id)}">${esc(what)} <small>${esc(c.kind)}${c.operator ? " · " + esc(c.operator) : ""}</small></a>`;
}

function renderDetails(d) {
  const rows = [
    ["seq_id", `<code>${esc(d.seq_id)}</code>`],
    ["file", `${esc(d.source_path)} <span class="muted">(${esc(d.source)}, ${esc(d.dataset)})</span>`],
    ["labels", [d.label, d.style].filter(Boolean).map(esc).join(" / ") || '<span class="muted">none</span>'],
    ["subject", esc(d.subject ?? "–")],
    ["split · kind", `<span class="pill split-${esc(d.split)}">${esc(d.split)}</span> <span class="pill kind-${esc(d.kind)}">${esc(d.kind)}</span>`],
    ["frames", `${d.n_frames} at ${d.fps} fps (${fmtS(d.duration)}), from ${fmtS(d.start_time)} into the take (clip ${d.clip_index + 1} of ${d.n_clips_in_take}); source ${(+d.source_fps).toFixed(2)} fps`],
  ];
  if (d.text && d.text.length) rows.push(["captions", d.text.map((t) => `<div class="caption">${esc(t)}</div>`).join("")]);
  if (d.tags && d.tags.length) rows.push(["tags", d.tags.map(esc).join(", ")]);
  let lineage = "";
  if (d.parents.length) lineage += `<div class="lineage"><span class="muted">made by</span> <strong>${esc(d.operator || "?")}</strong> <span class="muted">from</span> ${d.parents.map(chip).join(" ")}</div>`;
  if (d.children.length) lineage += `<div class="lineage"><span class="muted">clips made from it</span> ${d.children.map(chip).join(" ")}</div>`;
  const review = d.reviewable
    ? `<button type="button" id="review-button" class="${state.mode === "review" ? "active" : ""}">Review retargeting</button> <button type="button" id="clip-button" class="quiet">Clip only</button>`
    : `<span class="muted small">${esc(d.review_note)}</span>`;
  const id = encodeURIComponent(d.seq_id);
  const files = `<span class="downloads"><a href="/api/clip/${id}/download.glb" download>glTF</a> · <a href="/api/clip/${id}/download.bvh" download>BVH</a></span>`;
  $("details").innerHTML = `<div class="detail-actions">${review} ${files}</div><dl>${rows.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("")}</dl>${lineage}`;
}

function renderReview(r) {
  const e = r.errors;
  const body = $("bone-table").querySelector("tbody");
  body.innerHTML = e.bones.map((b) => `<tr><td>${esc(b.bone.replace("->", " → "))}</td><td>${b.mean == null ? "–" : b.mean.toFixed(2) + "°"}</td><td>${b.p90 == null ? "–" : b.p90.toFixed(2) + "°"}</td><td>${b.max == null ? "–" : b.max.toFixed(1) + "°"}</td></tr>`).join("");
  const a = e.all;
  $("review-notes").innerHTML = [
    `<li><strong>All bones, all frames:</strong> median ${a.median?.toFixed(2)}°, p90 ${a.p90?.toFixed(2)}°, max ${a.max?.toFixed(1)}° over ${e.bones.length} bones.</li>`,
    `<li>source: ${esc(r.source_info.source_path)} · ${esc(r.source_info.rig)} · ${r.source_info.fps} fps · ${esc(r.source_info.check)}</li>`,
    ...r.notes.map((n) => `<li>${esc(n)}</li>`),
  ].join("");
  drawErrors();
}

// The angle between each compared bone of the two figures as drawn now (canonical first, the
// source second), at the one instant the player poses both at: {mean, worst, bone} in degrees.
function overlayError() {
  const r = state.review;
  if (state.mode !== "review" || !r || !player || player.figures.length !== 2) return null;
  const [cp, sp] = [player.points(0), player.points(1)];
  const at = (names) => new Map((names || []).map((n, k) => [n, k]));
  const ci = at(r.canonical.points), si = at(r.source.points);
  const dir = (p, a, b) => [0, 1, 2].map((e) => p[b * 3 + e] - p[a * 3 + e]);
  let sum = 0, n = 0, worst = -1, bone = null;
  for (const { bone: name } of r.errors.bones) {
    const [a, b] = name.split("->");
    if (![a, b].every((k) => ci.has(k) && si.has(k))) continue;
    const u = dir(cp, ci.get(a), ci.get(b)), v = dir(sp, si.get(a), si.get(b));
    const cross = Math.hypot(u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]);
    const deg = (Math.atan2(cross, u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) * 180) / Math.PI;
    if (!isFinite(deg)) continue;
    sum += deg;
    n += 1;
    if (deg > worst) [worst, bone] = [deg, name];
  }
  return n ? { mean: sum / n, worst, bone } : null;
}

// The error chart's cursor and readout at the instant both figures are drawn at (player.instant):
// between two clip frames (the clip drawn between them), the frames' errors blended linearly.
function drawErrors() {
  if (state.mode !== "review" || !state.review) return;
  const e = state.review.errors;
  const t = player ? player.instant() : 0;
  const x = e.mean.map((_, i) => i / e.fps);
  lineChart($("error-chart"), {
    x,
    series: [
      { name: "worst", values: e.worst, colour: "#ea580c", fill: true },
      { name: "mean", values: e.mean, colour: "#2563eb", width: 2 },
    ],
    cursor: t,
    yUnit: "°",
  });
  const f = Math.min(e.mean.length - 1, Math.max(0, t * e.fps));
  const i = Math.floor(f + 1e-6), j = Math.min(e.mean.length - 1, i + 1), w = f - i < 1e-3 ? 0 : f - i;
  const blend = (v) => (v[i] == null || v[j] == null ? v[i] : v[i] + (v[j] - v[i]) * w);
  const m = blend(e.mean), worst = blend(e.worst), fmt = (v) => (v == null ? "–" : v.toFixed(2) + "°");
  const where = w ? `${t.toFixed(2)} s (between frames ${i + 1} and ${j + 1})` : `frame ${i + 1}`;
  const o = overlayError();
  const drawn = o ? ` · as drawn: mean ${fmt(o.mean)}, worst ${fmt(o.worst)}` : "";
  $("error-readout").textContent = `${where}: mean ${fmt(m)}, worst ${fmt(worst)} (${(e.worst_bone[w > 0.5 ? j : i] || "–").replace("->", " → ")})${drawn}`;
}

// ------------------------------------------------------------------------------------ runs
let genPlayer = null;

function updateGenRef() {
  const d = state.current;
  $("gen-ref").textContent = d ? d.title : "pick a clip in the Clips tab";
  $("generate").disabled = !(d && state.run);
}

async function selectRun(k) {
  const r = await api(`/api/runs/${k}`);
  state.run = r;
  for (const b of document.querySelectorAll("#run-list button")) b.classList.toggle("active", +b.dataset.run === k);
  const s = r.summary;
  const facts = ["epochs", "steps", "train_clips", "labels", "fps", "seconds"].filter((key) => s[key] != null).map((key) => `<span><b>${esc(s[key])}</b> ${esc(key.replace("_", " "))}</span>`).join("");
  const groups = Object.entries(r.curves.groups || {});
  $("run-body").innerHTML = `
    <div class="run-facts">${facts}</div>
    ${r.verdicts.map((v) => `<p class="verdict">${esc(v).replace(/\*\*(.+?)\*\*/g, "<strong>$1</strong>")}</p>`).join("")}
    ${groups.map(([g], i) => `<div class="curve"><h3>${esc(g)}</h3><div class="curve-legend" id="curve-legend-${i}"></div><canvas id="curve-${i}" height="170"></canvas></div>`).join("") || '<p class="muted">No curves recorded (metrics.csv).</p>'}
    <div class="figures">${r.figures.map((f) => `<figure><img src="/api/runs/${k}/figures/${f.index}" alt="${esc(f.title)}" loading="lazy"><figcaption>${esc(f.title)}</figcaption></figure>`).join("")}</div>`;
  groups.forEach(([, series], i) => {
    const names = Object.keys(series);
    lineChart($(`curve-${i}`), { x: r.curves.step, series: names.map((n, j) => ({ name: n, values: series[n], colour: CURVE_COLOURS[j % CURVE_COLOURS.length] })), xUnit: "step" });
    $(`curve-legend-${i}`).innerHTML = names.map((n, j) => `<span><i class="sw" style="background:${CURVE_COLOURS[j % CURVE_COLOURS.length]}"></i>${esc(n)}</span>`).join("");
  });
  $("gen-title").textContent = `Generate · ${r.title}`;
  updateGenRef();
}

async function generate() {
  if (!state.current || !state.run) return;
  const btn = $("generate");
  btn.disabled = true;
  btn.textContent = "Generating…";
  $("gen-problem").hidden = true;
  try {
    const body = { reference: state.current.seq_id, n: +$("gen-n").value, seed: Math.max(0, parseInt($("gen-seed").value, 10) || 0) };
    const r = await api(`/api/runs/${state.run.index}/generate`, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    if (!genPlayer) genPlayer = window.viewer.genPlayer = new Player($("gen-player"), { layout: "side", height: 440, inPlace: true }); // paths part: compare in place
    genPlayer.setClips(r.clips);
    genPlayer.play();
    document.body.dataset.generated = String(r.clips.length);
  } catch (e) {
    $("gen-problem").hidden = false;
    $("gen-problem").textContent = e.message;
  } finally {
    btn.textContent = "Generate";
    updateGenRef();
  }
}

function showTab(name) {
  for (const b of document.querySelectorAll("#tabs button")) b.classList.toggle("active", b.dataset.tab === name);
  $("clips-tab").hidden = name !== "clips";
  $("runs-tab").hidden = name !== "runs";
  if (name === "runs" && !state.run && state.info.runs.length) selectRun(0);
}

// ------------------------------------------------------------------------------------ wiring
function wire() {
  let timer = null;
  const later = () => {
    clearTimeout(timer);
    timer = setTimeout(() => {
      state.page = 0;
      loadTable({ refilter: true });
    }, 180);
  };
  $("search").addEventListener("input", later);
  $("min-s").addEventListener("input", later);
  $("max-s").addEventListener("input", later);
  $("facets").addEventListener("change", () => {
    state.page = 0;
    loadTable({ refilter: true });
  });
  $("filters").addEventListener("submit", (e) => e.preventDefault());
  $("filters").addEventListener("reset", () => setTimeout(() => {
    state.page = 0;
    loadTable({ refilter: true });
  }));
  $("table-head").addEventListener("click", (e) => {
    const th = e.target.closest("th[data-sort]");
    if (!th) return;
    state.order = state.sort === th.dataset.sort && state.order === "asc" ? "desc" : "asc";
    state.sort = th.dataset.sort;
    state.page = 0;
    loadTable();
  });
  $("table-body").addEventListener("click", (e) => {
    const tr = e.target.closest("tr[data-id]");
    if (!tr) return;
    if (e.target.classList.contains("pick")) {
      const row = state.rows.find((r) => r.seq_id === tr.dataset.id);
      e.target.checked ? state.picked.set(tr.dataset.id, row) : state.picked.delete(tr.dataset.id);
      return updatePicked();
    }
    selectClip(tr.dataset.id, { review: state.mode === "review" });
  });
  $("prev").addEventListener("click", () => {
    state.page = Math.max(0, state.page - 1);
    loadTable();
  });
  $("next").addEventListener("click", () => {
    state.page += 1;
    loadTable();
  });
  $("page-size").addEventListener("change", () => {
    state.size = +$("page-size").value;
    state.page = 0;
    loadTable();
  });
  $("play-together").addEventListener("click", playTogether);
  $("clear-picked").addEventListener("click", () => {
    state.picked.clear();
    updatePicked();
    renderTable();
  });
  document.body.addEventListener("click", (e) => {
    const a = e.target.closest("[data-goto]");
    if (a) {
      e.preventDefault();
      selectClip(a.dataset.goto);
    }
    if (e.target.id === "review-button" && state.current) showReview(state.current).then(() => renderDetails(state.current));
    if (e.target.id === "clip-button" && state.current) showClip(state.current).then(() => renderDetails(state.current));
  });
  $("review-modes").addEventListener("click", (e) => {
    const b = e.target.closest("button[data-layout]");
    if (!b || !player) return;
    state.layout = b.dataset.layout;
    for (const x of document.querySelectorAll("#review-modes button")) x.classList.toggle("active", x === b);
    player.setLayout(state.layout);
  });
  $("error-chart").addEventListener("click", (e) => {
    const c = $("error-chart").chartX;
    if (!c || !player) return;
    const rect = e.target.getBoundingClientRect();
    const u = (e.clientX - rect.left - c.l) / (c.r - c.l);
    player.pause();
    player.seek(c.x0 + Math.max(0, Math.min(1, u)) * (c.x1 - c.x0));
  });
  $("tabs").addEventListener("click", (e) => {
    const b = e.target.closest("button[data-tab]");
    if (b) showTab(b.dataset.tab);
  });
  $("run-list").addEventListener("click", (e) => {
    const b = e.target.closest("button[data-run]");
    if (b) selectRun(+b.dataset.run);
  });
  $("generate").addEventListener("click", generate);
  window.addEventListener("resize", () => drawErrors());
}

async function start() {
  const info = await api("/api/info");
  state.info = info;
  const sets = info.sets.map((s) => `${s.rows.toLocaleString()} ${s.name === "shards" ? "ingest" : s.name}`).join(" + ");
  $("build-line").innerHTML = `<strong>${esc(info.name)}</strong> · ${info.clips.toLocaleString()} clips (${esc(sets)}) · ${info.fps} fps`;
  if (info.skipped.length) notice("left out: " + info.skipped.join("; "));
  buildFilters(info);
  $("tabs").hidden = !info.runs.length; // one tab needs no tab bar
  if (info.runs.length) {
    $("runs-tab-button").hidden = false;
    $("run-list").innerHTML = info.runs.map((r) => `<button type="button" data-run="${r.index}">${esc(r.title)}</button>`).join("");
  }
  wire();
  await loadTable();
  const m = location.hash.match(/clip=([^&]+)/);
  if (m) selectClip(decodeURIComponent(m[1]));
  else if (state.rows.length) selectClip(state.rows[0].seq_id);
  document.body.dataset.ready = "1";
}

start();
