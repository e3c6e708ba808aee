// The dashboard: reads the API every few seconds and redraws. No build step, no dependencies.
"use strict";

// ?refresh_ms below the floor is raised to it: a shared link cannot make every open page poll hard.
const MIN_REFRESH_MS = 1000;
const REFRESH_MS = Math.max(MIN_REFRESH_MS, Number(new URLSearchParams(location.search).get("refresh_ms")) || 5000);
// Lists the page reads whole (runs, populations, Nash evaluations), a page of 200 at a time, up to this.
const MAX_LISTED = 1000;

// The API's own one-line reason when it refuses (its `message`), else the status.
async function refusal(path, response) {
  let reason = `HTTP ${response.status}`;
  try {
    const body = await response.json();
    if (body && body.message) reason = `HTTP ${response.status}: ${body.message}`;
  } catch (_) { /* not JSON: the status says it */ }
  return new Error(`${path}: ${reason}`);
}

async function getJson(path) {
  const response = await fetch(path, { headers: { Accept: "application/json" } });
  if (!response.ok) throw await refusal(path, response);
  return response.json();
}

// Every item of a paged list, newest first, following next_cursor.
async function getAll(path) {
  const items = [];
  let cursor = null;
  do {
    const separator = path.includes("?") ? "&" : "?";
    const page = await getJson(`${path}${separator}limit=200${cursor === null ? "" : `&cursor=${cursor}`}`);
    items.push(...page.items);
    cursor = page.next_cursor;
  } while (cursor !== null && items.length < MAX_LISTED);
  return items;
}

function cell(text, className) {
  const td = document.createElement("td");
  td.textContent = text;
  if (className) td.className = className;
  return td;
}

// A policy's or side's name, which may break after a ":" or "_" ("psro_uniform:psro-uniform-0-job151").
// A name that leads to its page
function linkCell(href, text) {
  const td = nameCell(text);
  const a = document.createElement("a");
  a.href = href;
  a.append(...td.childNodes);
  td.replaceChildren(a);
  return td;
}

function nameCell(text) {
  const td = document.createElement("td");
  td.className = "name";
  String(text).split(/(?<=[:_])/).forEach((part, k) => {
    if (k) td.append(document.createElement("wbr"));
    td.append(part);
  });
  return td;
}

// Cells under a header marked "num" (short figures) are marked so too: they never wrap.
// `empty`: what an empty table says instead (what to run to fill it)
function fillTable(id, rows, empty) {
  const table = typeof id === "string" ? document.getElementById(id) : id;  // its id, or the table
  const numeric = [...table.tHead.rows[0].cells].map((th) => th.classList.contains("num"));
  if (!rows.length && empty) {
    const td = cell(empty, "note");
    td.colSpan = numeric.length;
    const tr = document.createElement("tr");
    tr.append(td);
    table.tBodies[0].replaceChildren(tr);
    return;
  }
  table.tBodies[0].replaceChildren(...rows.map((cells) => {
    const tr = document.createElement("tr");
    tr.append(...cells.map((c, k) => (c instanceof Node ? c : cell(c, numeric[k] ? "num" : ""))));
    return tr;
  }));
}

function when(iso) {
  if (!iso) return "";
  const moment = new Date(iso);
  const today = moment.toDateString() === new Date().toDateString();
  return today ? moment.toLocaleTimeString() : moment.toLocaleString();
}

function rate(value, ci) {
  if (value === null || value === undefined) return "–";
  return `${(100 * value).toFixed(1)}% [${(100 * ci[0]).toFixed(1)}, ${(100 * ci[1]).toFixed(1)}]`;
}

// "time limit 3; landed in court: A 4, B 9; ..." from /results' point_ends
function pointEnds(ends) {
  return Object.entries(ends || {}).map(([reason, counts]) => {
    const name = reason.replaceAll("_", " ");
    if (Object.keys(counts).length === 1 && "draw" in counts) return `${name} ${counts.draw}`;
    const sides = [["a", "A"], ["b", "B"], ["draw", "draw"]].filter(([k]) => counts[k]).map(([k, label]) => `${label} ${counts[k]}`);
    return `${name}: ${sides.join(", ")}`;
  }).join("; ");
}

function weightCell(weight) {
  const td = document.createElement("td");
  td.className = "weight";
  if (weight === null) {
    td.textContent = "–";
    return td;
  }
  const bar = document.createElement("span");
  bar.className = "bar";
  bar.style.width = `${Math.round(weight * 60)}px`;
  td.append(bar, ` ${weight.toFixed(3)}`);
  return td;
}

// ------------------------------------------------------------ the league: runs and populations
// What one refresh read, for the panels that name things: runs by id, populations by id.
const league = { runs: new Map(), populations: new Map() };

function runName(runId) {
  const run = league.runs.get(runId);
  return run ? run.name : `run ${runId}`;
}

// A population's name with its run's: several runs have a "stage2".
function populationLabel(p) {
  return `${runName(p.run_id)} / ${p.name}`;
}

// The runs that have populations, newest first, each with its populations in the order they were made.
function byRun(populations) {
  const groups = new Map();
  for (const p of [...populations].sort((a, b) => a.id - b.id)) {
    if (!groups.has(p.run_id)) groups.set(p.run_id, []);
    groups.get(p.run_id).push(p);
  }
  return [...groups.entries()].sort(([a], [b]) => b - a);
}

function populationCard(p) {
  const div = document.createElement("div");
  div.className = "population";
  div.dataset.populationId = p.id;
  const title = document.createElement("h3");
  const strategy = p.meta_strategy ? `${p.meta_strategy.solver}, iteration ${p.meta_strategy.iteration}` : "no meta-strategy yet";
  const titleLink = document.createElement("a");
  titleLink.href = `#/populations/${p.id}`;
  titleLink.textContent = populationLabel(p);
  title.append(titleLink, ` (${strategy})`);
  const table = document.createElement("table");
  table.innerHTML = "<thead><tr><th>#</th><th>policy</th><th>meta-strategy weight</th></tr></thead><tbody></tbody>";
  table.tBodies[0].append(...p.members.map((m) => {
    const tr = document.createElement("tr");
    tr.append(cell(m.position, "num"), linkCell(`#/policies/${m.policy_id}`, m.policy_name), weightCell(m.weight));
    return tr;
  }));
  div.append(title, table);
  return div;
}

// One folding group per run, the newest open; a group a person opened or closed stays so.
function drawPopulations(groups) {
  const box = document.getElementById("populations");
  const open = new Map([...box.querySelectorAll(".run-group")].map((d) => [d.dataset.runId, d.open]));
  box.replaceChildren(...groups.map(([runId, populations], k) => {
    const group = document.createElement("details");
    group.className = "run-group";
    group.dataset.runId = runId;
    group.open = open.has(String(runId)) ? open.get(String(runId)) : k === 0;
    const summary = document.createElement("summary");
    const run = league.runs.get(runId);
    const detail = document.createElement("span");
    detail.className = "note";
    detail.textContent = ` ${run ? `${run.status}, ` : ""}${populations.length} population${populations.length === 1 ? "" : "s"}`;
    summary.append(`run ${runId}: ${runName(runId)}`, detail);
    const grid = document.createElement("div");
    grid.className = "population-grid";
    grid.append(...populations.map(populationCard));
    group.append(summary, grid);
    return group;
  }));
}

// ---------------------------------------------------------------------- the win-rate matrix
// It opens on the largest population of the newest run that trained one (the first made, of
// equals): an experiment's populations are copies whose members never played each other there.
function defaultPopulation(groups) {
  if (!groups.length) return null;
  const trained = ([runId]) => !("experiment" in ((league.runs.get(runId) || {}).config || {}));
  const [, populations] = groups.find(trained) || groups[0];
  return populations.reduce((best, p) => (p.members.length > best.members.length ? p : best));
}

// The picker lists, by run, the populations of two members or more: one member's matrix is a
// single square of itself against itself.
function drawMatrixChoice(groups) {
  const select = document.getElementById("matrix-population");
  const chosen = select.value;
  const matrices = groups.map(([runId, ps]) => [runId, ps.filter((p) => p.members.length > 1)])
    .filter(([, ps]) => ps.length);
  select.replaceChildren(...matrices.map(([runId, populations]) => {
    const group = document.createElement("optgroup");
    group.label = `run ${runId}: ${runName(runId)}`;
    group.append(...populations.map((p) => new Option(`${p.name} (${p.members.length})`, p.id)));
    return group;
  }));
  const fallback = defaultPopulation(matrices);
  if ([...select.options].some((o) => o.value === chosen)) select.value = chosen;
  else if (fallback) select.value = String(fallback.id);
}

function drawHeatmap() {
  const id = document.getElementById("matrix-population").value;
  const shown = document.getElementById("heatmap");
  const note = document.getElementById("matrix-note");
  if (!id) {
    shown.removeAttribute("src");
    shown.hidden = true;
    note.textContent = "no population of two members or more yet: hcsp league run presets/quickstart.toml trains one";
    return;
  }
  const population = league.populations.get(Number(id));
  const size = population ? population.members.length : 0;
  note.textContent = population ? `${populationLabel(population)}: ${size} polic${size === 1 ? "y" : "ies"}, row against column` : "";
  // Swap in the new image only once it has loaded, so the old one stays up meanwhile. The
  // server caches it until a new result arrives; the stamp defeats the browser's cache.
  const next = new Image();
  next.id = shown.id;
  next.alt = shown.alt;
  const url = `/populations/${id}/matrix.png?t=${Date.now()}`;
  next.onload = () => document.getElementById("heatmap").replaceWith(next);  // (shown: not hidden)
  next.onerror = async () => {
    try {
      const response = await fetch(url);
      note.textContent = response.ok ? "the heatmap did not load" : (await refusal(url, response)).message;
    } catch (error) {
      note.textContent = `the heatmap did not load: ${error.message}`;
    }
  };
  next.src = url;
}

// ------------------------------------------------------------------------- Nash averaging
// It opens on the newest evaluation of the most policies; the picker lists every one.
function defaultEvaluation(evaluations) {
  return evaluations.reduce((best, e) => (best === null || e.policy_ids.length > best.policy_ids.length ? e : best), null);
}

const nash = { evaluations: new Map() };

function drawNashChoice(evaluations) {
  nash.evaluations = new Map(evaluations.map((e) => [String(e.id), e]));
  const select = document.getElementById("nash-evaluation");
  const chosen = select.value;
  select.replaceChildren(...evaluations.map((e) => new Option(
    `${e.id}: ${e.policy_ids.length} policies, ${e.run_id ? runName(e.run_id) : "no run"}, ${when(e.created_at)}`, e.id,
  )));
  const fallback = defaultEvaluation(evaluations);
  if (nash.evaluations.has(chosen)) select.value = chosen;
  else if (fallback) select.value = String(fallback.id);
}

function drawNash() {
  const evaluation = nash.evaluations.get(document.getElementById("nash-evaluation").value);
  const title = document.getElementById("nash-title");
  if (!evaluation) {
    title.textContent = "no evaluation yet: hcsp eval nash-averaging --policies A B C plays every pair and solves one";
    fillTable("nash-weights", []);
    fillTable("nash-results", []);
    return;
  }
  const populations = [...league.populations.values()];
  const policyNames = new Map(populations.flatMap((p) => p.members.map((m) => [m.policy_id, m.policy_name])));
  const of = evaluation.run_id ? ` of run ${evaluation.run_id}: ${runName(evaluation.run_id)}` : "";
  title.textContent = `evaluation ${evaluation.id} (${evaluation.solver})${of}, ${evaluation.policy_ids.length} policies, ${when(evaluation.created_at)}`;
  fillTable("nash-weights", evaluation.policy_ids.map((id, k) => [
    nameCell(policyNames.get(id) || `policy ${id}`), weightCell(evaluation.weights[k]),
  ]));
  fillTable("nash-results", Object.entries(evaluation.results).map(([id, result]) => {
    const population = league.populations.get(Number(id));
    return [
      population ? populationLabel(population) : `population ${id}`,
      typeof result.win_rate === "number" ? `${(100 * result.win_rate).toFixed(1)}%` : "–",
    ];
  }));
}

function progressCell(job) {
  const td = document.createElement("td");
  const bar = document.createElement("progress");
  bar.max = 1;
  bar.value = job.progress;
  td.append(bar, ` ${Math.round(job.progress * 100)}%`);
  return td;
}

// "3 min", "2.5 h", "4 d": a duration in seconds as a reader takes it in
function duration(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  if (seconds < 90) return `${Math.round(seconds)} s`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min`;
  if (seconds < 172800) return `${(seconds / 3600).toFixed(1)} h`;
  return `${Math.round(seconds / 86400)} d`;
}

// A job's or a run's state, and "dead" when it has been silent longer than its run allows
function stateCell(state, stale, silentFor) {
  const td = cell(state);
  if (stale) {
    const badge = document.createElement("span");
    badge.className = "dead";
    badge.textContent = "dead";
    badge.title = `no heartbeat for ${silentFor}: its process is gone; run its command again to resume it`;
    td.append(" ", badge);
  }
  return td;
}

function sinceCell(iso) {
  return iso ? `${duration((Date.now() - new Date(iso).getTime()) / 1000)} ago` : "–";
}

async function refresh() {
  const status = document.getElementById("status");
  try {
    const [runs, populations, jobs, results, evaluations, replays] = await Promise.all([
      getAll("/runs"),
      getAll("/populations"),
      getJson("/jobs?state=running&state=queued&limit=20"),
      getJson("/results?limit=10"),
      getAll("/nash-evaluations"),
      getJson("/replays?limit=20"),
    ]);
    league.runs = new Map(runs.map((r) => [r.id, r]));
    league.populations = new Map(populations.map((p) => [p.id, p]));
    const groups = byRun(populations);
    const counts = new Map(groups.map(([runId, ps]) => [runId, ps.length]));
    await drawReport();
    drawReplayList(replays.items);
    fillTable("runs", runs.map((r) => [
      r.id, linkCell(`#/runs/${r.id}`, r.name), stateCell(r.status, r.stale, sinceCell(r.last_heartbeat_at)), counts.get(r.id) || 0,
      when(r.created_at), sinceCell(r.last_heartbeat_at),
    ]), "no runs yet: hcsp league run presets/quickstart.toml starts one");
    drawPopulations(groups);
    drawMatrixChoice(groups);
    drawHeatmap();
    drawNashChoice(evaluations);
    drawNash();
    fillTable("jobs", jobs.items.map((j) => [
      j.id, j.kind, stateCell(j.state, j.stale, duration(j.heartbeat_age_s)), progressCell(j),
      j.steps_per_s === null || j.steps_per_s === undefined ? "–" : Math.round(j.steps_per_s).toLocaleString("en"),
      duration(j.eta_s), j.state === "running" ? `${duration(j.heartbeat_age_s)} ago` : "–", j.worker || "",
    ]), "no job running or queued");
    fillTable("results", results.items.map((r) => [
      r.id, nameCell(r.side_a.name), nameCell(r.side_b.name), `${r.wins} / ${r.draws} / ${r.losses}`, rate(r.win_rate, r.ci95),
      rate(r.decisive_rate, r.decisive_ci95), pointEnds(r.point_ends), when(r.created_at),
    ]), "no results yet: a league run, hcsp eval matchup A B --db URL or an experiment records them");
    status.textContent = `updated ${new Date().toLocaleTimeString()} (every ${REFRESH_MS / 1000} s)`;
  } catch (error) {
    status.textContent = `could not refresh: ${error.message}`;
  }
}

// ------------------------------------------------------------------------ the results report
async function drawReport() {
  const [report] = (await getJson("/reports?limit=1")).items;
  const title = document.getElementById("report-title");
  if (!report) {
    title.textContent = "no report yet: hcsp report RUN... --out docs/results.md --record writes one";
    fillTable("report", []);
    return;
  }
  // the summary first: the headline run's rows (the report's first run), then every other row
  const first = report.runs.length ? ` (${report.runs[0]})` : null;
  const ours = (row) => first !== null && row.what.endsWith(first);
  const rows = [...report.headline.filter(ours), ...report.headline.filter((row) => !ours(row))];
  title.textContent = `report ${report.id} (${report.path}), ${when(report.created_at)}, of ${report.runs.length} runs; `
    + `first, the headline${first ?? ""} against each opponent`;
  title.title = report.runs.join(", ");
  fillTable("report", rows.map((row) => [
    ours(row) ? row.what.slice(0, -first.length) : row.what, row.decisive || "–", row.ours, row.paper,
  ]));
  [...document.querySelectorAll("#report tbody tr")].forEach((tr, k) => tr.classList.toggle("headline", k < report.headline.filter(ours).length));
}

// ----------------------------------------------------------------------- the replay viewer
// Draws a replay's frames (decoded from its MCAP file by /replays/{id}/frames) on two canvases,
// the court from above (x, y) and from the side (x, z), at real time, looping. A replay that
// cannot be shown (its file missing, outside the folders the API serves, or corrupt) leaves the
// canvases empty and says why, in the API's words.
const TEAM_COLORS = ["#d9402f", "#3366d9"];
const BALL_COLOR = "#ff8c00";
const TRAIL_STEPS = 40;
const viewer = { replay: null, loadedId: null, start: 0, playing: true, pausedAt: 0, shownAt: null, step: 0 };

function replayLabel(r) {
  const meta = r.meta || {};
  const outcome = meta.outcome ? `, ${meta.outcome}${meta.reason ? ` (${meta.reason})` : ""}` : "";
  const run = r.run_id ? ` (${runName(r.run_id)})` : "";
  return `${r.id}: ${r.name}${run}, ${r.duration_s.toFixed(1)} s${outcome}`;
}

function drawReplayList(replays) {
  const select = document.getElementById("replay-select");
  const chosen = select.value;
  select.replaceChildren(...replays.map((r) => new Option(replayLabel(r), r.id)));
  if (replays.some((r) => String(r.id) === chosen)) select.value = chosen;
  if (!replays.length) document.getElementById("replay-time").textContent = "no replays yet";
  if (select.value && select.value !== viewer.loadedId) loadReplay(select.value);
}

function showReplayProblem(text) {
  const reason = document.getElementById("replay-reason");
  reason.hidden = !text;
  reason.textContent = text ? `replay cannot be shown: ${text}` : "";
}

function clearViews() {
  document.querySelector(".views").hidden = true;
  for (const id of ["replay-play", "replay-seek", "replay-download", "replay-legend"]) {
    document.getElementById(id).hidden = true;
  }
  for (const id of ["replay-top", "replay-side"]) {
    const canvas = document.getElementById(id);
    canvas.getContext("2d").clearRect(0, 0, canvas.width, canvas.height);
    delete canvas.dataset.step;
  }
}

async function loadReplay(id) {
  viewer.loadedId = id;
  viewer.replay = null;
  clearViews();
  showReplayProblem("");
  document.getElementById("replay-events").textContent = "";
  document.getElementById("replay-time").textContent = `loading replay ${id}…`;
  const path = `/replays/${id}/frames`;
  let replay;
  try {
    const response = await fetch(path, { headers: { Accept: "application/json" } });
    if (!response.ok) {
      let reason = `HTTP ${response.status}`;
      try {
        reason = (await response.json()).message || reason;
      } catch (_) { /* not JSON: the status says it */ }
      if (viewer.loadedId !== id) return;
      document.getElementById("replay-time").textContent = `replay ${id}: HTTP ${response.status}`;
      showReplayProblem(reason);
      return;
    }
    replay = await response.json();
  } catch (error) {
    if (viewer.loadedId !== id) return;
    document.getElementById("replay-time").textContent = `replay ${id}`;
    showReplayProblem(`the API did not answer (${error.message})`);
    return;
  }
  if (viewer.loadedId !== id) return; // another was chosen meanwhile
  viewer.replay = replay;
  document.querySelector(".views").hidden = false;
  const seek = document.getElementById("replay-seek");
  seek.max = String(Math.max(replay.times_s.length - 1, 0));
  const download = document.getElementById("replay-download");
  download.href = `/replays/${id}/file`;
  download.download = `replay-${id}.mcap`;
  const legend = document.getElementById("replay-legend");
  legend.replaceChildren(...teamLegend(replay));
  for (const shown of [seek, download, legend, document.getElementById("replay-play")]) shown.hidden = false;
  viewer.start = performance.now();
  viewer.pausedAt = 0;
  const events = replay.events.filter((e) => e.type !== "net_crossing").map((e) => {
    if (e.type === "point") return `${e.time_s.toFixed(2)} s: point, ${e.reason} (winner ${e.winner ?? "none"})`;
    return `${e.time_s.toFixed(2)} s: ${e.legal === false ? "illegal " : ""}hit by drone ${e.drone}`;
  });
  document.getElementById("replay-events").textContent = events.join(" · ");
}

// The court and a metre around it (what lies further, a drone that flew off, is cut off); from the
// side, up to just above the ball's highest point.
const VIEW_MARGIN_M = 1.0;
const VIEW_MAX_HEIGHT_M = 10.0;

function viewBox(replay, vertical) {
  const c = replay.court;
  const x = [-c.half_length - VIEW_MARGIN_M, c.half_length + VIEW_MARGIN_M];
  if (!vertical) return [...x, -c.half_width - VIEW_MARGIN_M, c.half_width + VIEW_MARGIN_M];
  const ball = replay.frames.indexOf("ball");
  const top = Math.max(c.net_height, ...replay.positions.map((step) => step[ball][2])) + 0.5;
  return [...x, 0, Math.min(top, VIEW_MAX_HEIGHT_M)];
}

function drawView(canvas, replay, step, vertical) {
  const ctx = canvas.getContext("2d");
  const [x0, x1, y0, y1] = viewBox(replay, vertical);
  const scale = Math.min(canvas.width / (x1 - x0), canvas.height / (y1 - y0));
  const px = (x) => (x - x0) * scale;
  const py = (y) => canvas.height - (y - y0) * scale;
  const c = replay.court;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (vertical) {
    ctx.strokeStyle = "#8a6d3b";
    ctx.lineWidth = 3;
    ctx.beginPath(); ctx.moveTo(px(-c.half_length), py(0)); ctx.lineTo(px(c.half_length), py(0)); ctx.stroke();
    ctx.strokeStyle = "#000";
    ctx.beginPath(); ctx.moveTo(px(0), py(0)); ctx.lineTo(px(0), py(c.net_height)); ctx.stroke();
  } else {
    ctx.fillStyle = "#d9b98a";
    ctx.fillRect(px(-c.half_length), py(c.half_width), 2 * c.half_length * scale, 2 * c.half_width * scale);
    ctx.strokeStyle = "#000";
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(px(0), py(-c.half_width)); ctx.lineTo(px(0), py(c.half_width)); ctx.stroke();
  }
  const v = vertical ? 2 : 1;
  const ball = replay.frames.indexOf("ball");
  ctx.strokeStyle = BALL_COLOR;
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  for (let k = Math.max(0, step - TRAIL_STEPS); k <= step; k += 1) {
    const p = replay.positions[k][ball];
    if (k === Math.max(0, step - TRAIL_STEPS)) ctx.moveTo(px(p[0]), py(p[v])); else ctx.lineTo(px(p[0]), py(p[v]));
  }
  ctx.stroke();
  replay.frames.forEach((name, f) => {
    const p = replay.positions[step][f];
    ctx.beginPath();
    if (name === "ball") {
      ctx.fillStyle = BALL_COLOR;
      ctx.arc(px(p[0]), py(p[v]), 5, 0, 2 * Math.PI);
    } else {
      const drone = Number(name.replace("drone", ""));
      ctx.fillStyle = TEAM_COLORS[replay.teams[drone]] || "#555";
      ctx.arc(px(p[0]), py(p[v]), 7, 0, 2 * Math.PI);
    }
    ctx.fill();
    if (name !== "ball") {  // the drone's number, as the events and the legend name it
      ctx.fillStyle = "#fff";
      ctx.font = "bold 10px sans-serif";
      ctx.textAlign = "center";
      ctx.textBaseline = "middle";
      ctx.fillText(name.replace("drone", ""), px(p[0]), py(p[v]));
    }
  });
}

// "● team 0: drones 0, 1, 2 ● team 1: drones 3, 4, 5 ● the ball, with its last 0.8 s"
function teamLegend(replay) {
  const parts = [];
  const swatch = (color) => {
    const dot = document.createElement("span");
    dot.className = "swatch";
    dot.style.background = color;
    return dot;
  };
  TEAM_COLORS.forEach((color, team) => {
    const drones = replay.teams.map((t, d) => [t, d]).filter(([t]) => t === team).map(([, d]) => d);
    if (drones.length) parts.push(swatch(color), ` team ${team}: drones ${drones.join(", ")} `);
  });
  const dt = replay.times_s.length > 1 ? replay.times_s[1] - replay.times_s[0] : 0;
  parts.push(swatch(BALL_COLOR), ` the ball, with its last ${(TRAIL_STEPS * dt).toFixed(1)} s`);
  return parts;
}

function animate(now) {
  const replay = viewer.replay;
  if (replay && replay.times_s.length) {
    const times = replay.times_s;
    const duration = times[times.length - 1] - times[0];
    const elapsed = viewer.playing ? (now - viewer.start) / 1000 : viewer.pausedAt;
    viewer.shownAt = elapsed;  // the time of the frame on screen, where a pause holds it
    const t = times[0] + (duration > 0 ? elapsed % (duration + 0.5) : 0);
    let step = 0;
    while (step + 1 < times.length && times[step + 1] <= t) step += 1;
    viewer.step = step;
    const seek = document.getElementById("replay-seek");
    if (document.activeElement !== seek) seek.value = String(step);
    for (const [id, vertical] of [["replay-top", false], ["replay-side", true]]) {
      const canvas = document.getElementById(id);
      drawView(canvas, replay, step, vertical);
      canvas.dataset.step = String(step);
    }
    document.getElementById("replay-time").textContent =
      `${(times[step] - times[0]).toFixed(2)} s of ${duration.toFixed(2)} s, step ${step + 1} of ${times.length}`;
  }
  requestAnimationFrame(animate);
}

document.getElementById("replay-play").addEventListener("click", (event) => {
  if (viewer.playing) {
    // hold the frame on screen (a later time could show the next step once paused)
    viewer.pausedAt = viewer.shownAt ?? (performance.now() - viewer.start) / 1000;
  } else {
    viewer.start = performance.now() - viewer.pausedAt * 1000;
  }
  viewer.playing = !viewer.playing;
  event.target.textContent = viewer.playing ? "pause" : "play";
});
document.getElementById("replay-seek").addEventListener("input", (event) => {
  // a seek holds the point at the chosen step; play goes on from there
  const replay = viewer.replay;
  if (!replay) return;
  viewer.pausedAt = replay.times_s[Number(event.target.value)] - replay.times_s[0];
  viewer.playing = false;
  document.getElementById("replay-play").textContent = "play";
});
document.getElementById("replay-select").addEventListener("change", (event) => loadReplay(event.target.value));
document.getElementById("matrix-population").addEventListener("change", drawHeatmap);
document.getElementById("nash-evaluation").addEventListener("change", drawNash);
requestAnimationFrame(animate);
refresh();
setInterval(refresh, REFRESH_MS);
