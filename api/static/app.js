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
    const [runs, populations, jobs, results, nash] = await Promise.all([
      getJson("/runs?limit=10"),
      getJson("/populations?limit=20"),
      getJson("/jobs?state=running&state=queued&limit=20"),
      getJson("/results?limit=10"),
      getJson("/nash-evaluations?limit=1"),
    ]);
    fillTable("runs", runs.items.map((r) => [r.id, r.name, r.status, when(r.created_at)]));
    drawPopulations(populations.items);
    drawHeatmap();
    drawNash(nash.items[0], populations.items);
    fillTable("jobs", jobs.items.map((j) => [j.id, j.kind, j.state, progressCell(j.progress), j.worker || ""]));
    fillTable("results", results.items.map((r) => [
      r.id, r.side_a.name, r.side_b.name, `${r.wins} / ${r.draws} / ${r.losses}`, when(r.created_at),
    ]));
    status.textContent = `updated ${new Date().toLocaleTimeString()} (every ${REFRESH_MS / 1000} s)`;
  } catch (error) {
    status.textContent = `could not refresh: ${error.message}`;
  }
}

document.getElementById("matrix-population").addEventListener("change", drawHeatmap);
refresh();
setInterval(refresh, REFRESH_MS);
