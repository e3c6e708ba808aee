// The dashboard: reads the API every few seconds and redraws. No build step, no dependencies.
"use strict";

// ?refresh_ms below the floor is raised to it: a shared link cannot make every open page poll hard.
const MIN_REFRESH_MS = 1000;
const REFRESH_MS = Math.max(MIN_REFRESH_MS, Number(new URLSearchParams(location.search).get("refresh_ms")) || 5000);

async function getJson(path) {
  const response = await fetch(path, { headers: { Accept: "application/json" } });
  if (!response.ok) throw new Error(`${path}: HTTP ${response.status}`);
  return response.json();
}

function cell(text) {
  const td = document.createElement("td");
  td.textContent = text;
  return td;
}

function fillTable(id, rows) {
  const body = document.querySelector(`#${id} tbody`);
  body.replaceChildren(...rows.map((cells) => {
    const tr = document.createElement("tr");
    tr.append(...cells.map((c) => (c instanceof Node ? c : cell(c))));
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
  if (weight === null) {
    td.textContent = "–";
    return td;
  }
  const bar = document.createElement("span");
  bar.className = "bar";
  bar.style.width = `${Math.round(weight * 120)}px`;
  td.append(bar, ` ${weight.toFixed(3)}`);
  return td;
}

function drawPopulations(populations) {
  const box = document.getElementById("populations");
  box.replaceChildren(...populations.map((p) => {
    const div = document.createElement("div");
    div.className = "population";
    div.dataset.populationId = p.id;
    const title = document.createElement("h3");
    const strategy = p.meta_strategy ? `${p.meta_strategy.solver}, iteration ${p.meta_strategy.iteration}` : "no meta-strategy yet";
    title.textContent = `${p.name} (${strategy})`;
    const table = document.createElement("table");
    table.innerHTML = "<thead><tr><th>#</th><th>policy</th><th>weight</th></tr></thead><tbody></tbody>";
    table.tBodies[0].append(...p.members.map((m) => {
      const tr = document.createElement("tr");
      tr.append(cell(m.position), cell(m.policy_name), weightCell(m.weight));
      return tr;
    }));
    div.append(title, table);
    return div;
  }));
  const select = document.getElementById("matrix-population");
  const chosen = select.value;
  select.replaceChildren(...populations.map((p) => new Option(p.name, p.id)));
  if (populations.some((p) => String(p.id) === chosen)) select.value = chosen;
}

function drawHeatmap() {
  const id = document.getElementById("matrix-population").value;
  const shown = document.getElementById("heatmap");
  if (!id) {
    shown.removeAttribute("src");
    return;
  }
  // Swap in the new image only once it has loaded, so the old one stays up meanwhile. The
  // server caches it until a new result arrives; the stamp defeats the browser's cache.
  const next = new Image();
  next.id = shown.id;
  next.alt = shown.alt;
  next.onload = () => document.getElementById("heatmap").replaceWith(next);
  next.src = `/populations/${id}/matrix.png?t=${Date.now()}`;
}

function progressCell(progress) {
  const td = document.createElement("td");
  const bar = document.createElement("progress");
  bar.max = 1;
  bar.value = progress;
  td.append(bar, ` ${Math.round(progress * 100)}%`);
  return td;
}

function drawNash(evaluation, populations) {
  const title = document.getElementById("nash-title");
  if (!evaluation) {
    title.textContent = "no evaluation yet";
    fillTable("nash-weights", []);
    fillTable("nash-results", []);
    return;
  }
  const policyNames = new Map(populations.flatMap((p) => p.members.map((m) => [m.policy_id, m.policy_name])));
  const populationNames = new Map(populations.map((p) => [String(p.id), p.name]));
  title.textContent = `evaluation ${evaluation.id} (${evaluation.solver}), ${when(evaluation.created_at)}`;
  fillTable("nash-weights", evaluation.policy_ids.map((id, k) => [
    policyNames.get(id) || `policy ${id}`, weightCell(evaluation.weights[k]),
  ]));
  fillTable("nash-results", Object.entries(evaluation.results).map(([id, result]) => [
    populationNames.get(id) || `population ${id}`,
    typeof result.win_rate === "number" ? result.win_rate.toFixed(3) : "",
  ]));
}

async function refresh() {
  const status = document.getElementById("status");
  try {
    const [runs, populations, jobs, results, nash, replays] = await Promise.all([
      getJson("/runs?limit=10"),
      getJson("/populations?limit=20"),
      getJson("/jobs?state=running&state=queued&limit=20"),
      getJson("/results?limit=10"),
      getJson("/nash-evaluations?limit=1"),
      getJson("/replays?limit=20"),
    ]);
    await drawReport();
    drawReplayList(replays.items);
    fillTable("runs", runs.items.map((r) => [r.id, r.name, r.status, when(r.created_at)]));
    drawPopulations(populations.items);
    drawHeatmap();
    drawNash(nash.items[0], populations.items);
    fillTable("jobs", jobs.items.map((j) => [j.id, j.kind, j.state, progressCell(j.progress), j.worker || ""]));
    fillTable("results", results.items.map((r) => [
      r.id, r.side_a.name, r.side_b.name, `${r.wins} / ${r.draws} / ${r.losses}`, rate(r.win_rate, r.ci95),
      rate(r.decisive_rate, r.decisive_ci95), pointEnds(r.point_ends), when(r.created_at),
    ]));
    status.textContent = `updated ${new Date().toLocaleTimeString()} (every ${REFRESH_MS / 1000} s)`;
  } catch (error) {
    status.textContent = `could not refresh: ${error.message}`;
  }
}

// ------------------------------------------------------------------------ the results report
async function drawReport() {
  const response = await fetch("/reports/latest", { headers: { Accept: "application/json" } });
  const title = document.getElementById("report-title");
  if (response.status === 404) {
    title.textContent = "no report yet: hcsp report RUN... --out docs/results.md writes one";
    fillTable("report", []);
    return;
  }
  if (!response.ok) throw new Error(`/reports/latest: HTTP ${response.status}`);
  const report = await response.json();
  title.textContent = `report ${report.id} (${report.path}), ${when(report.created_at)}: runs ${report.runs.join(", ")}`;
  fillTable("report", report.headline.map((row) => [row.what, row.ours, row.decisive || "–", row.paper]));
}

// ----------------------------------------------------------------------- the replay viewer
// Draws a replay's frames (decoded from its MCAP file by /replays/{id}/frames) on two canvases,
// the court from above (x, y) and from the side (x, z), at real time, looping.
const TEAM_COLORS = ["#d9402f", "#3366d9"];
const BALL_COLOR = "#ff8c00";
const TRAIL_STEPS = 40;
const viewer = { replay: null, loadedId: null, start: 0, playing: true, pausedAt: 0, shownAt: null, step: 0 };

function replayLabel(r) {
  const meta = r.meta || {};
  const outcome = meta.outcome ? `, ${meta.outcome}${meta.reason ? ` (${meta.reason})` : ""}` : "";
  return `${r.id}: ${r.name}, ${r.duration_s.toFixed(1)} s${outcome}`;
}

function drawReplayList(replays) {
  const select = document.getElementById("replay-select");
  const chosen = select.value;
  select.replaceChildren(...replays.map((r) => new Option(replayLabel(r), r.id)));
  if (replays.some((r) => String(r.id) === chosen)) select.value = chosen;
  if (select.value && select.value !== viewer.loadedId) loadReplay(select.value);
}

async function loadReplay(id) {
  viewer.loadedId = id;
  const replay = await getJson(`/replays/${id}/frames`);
  if (viewer.loadedId !== id) return; // another was chosen meanwhile
  viewer.replay = replay;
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
  });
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
document.getElementById("replay-select").addEventListener("change", (event) => loadReplay(event.target.value));
document.getElementById("matrix-population").addEventListener("change", drawHeatmap);
requestAnimationFrame(animate);
refresh();
setInterval(refresh, REFRESH_MS);
