// The dashboard's pages with their own URLs (#/runs, #/runs/ID, #/populations/ID, #/policies/ID),
// drawn from the API beside the overview (app.js, whose helpers this file uses). No build step.
"use strict";

const PAGE_SIZE = 50;

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (key === "class") node.className = value; else node.setAttribute(key, value);
  }
  node.append(...children.filter((c) => c !== null && c !== undefined));
  return node;
}

function link(href, text) {
  return el("a", { href }, text);
}

function runLink(run) {
  return link(`#/runs/${run.id}`, run.name);
}

// A table of `headers` (a header starting with "#" is a number column) and rows of cells
function table(headers, rows, empty) {
  const t = el("table", {}, el("thead", {}, el("tr", {}, ...headers.map((h) => el("th", h.startsWith("#") ? { class: "num" } : {},
    h.replace(/^#/, ""))))), el("tbody"));
  fillTable(t, rows, empty);
  return el("div", { class: "table-wrap" }, t);
}

// A definition list; a value drawn as a table cell (a state with its badge) gives its contents
function facts(pairs) {
  const value = (v) => (v instanceof HTMLTableCellElement ? [...v.childNodes] : [v]);
  return el("dl", { class: "facts" }, ...pairs.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, ...value(v))]));
}

function section(title, ...children) {
  return el("section", { class: "wide" }, el("h2", {}, title), ...children);
}

function runKind(run) {
  const config = run.config || {};
  if ("experiment" in config) return `experiment (${config.experiment.kind})`;
  if ("exploitability" in config) return "exploitability evaluation";
  return "league run";
}

// ------------------------------------------------------------------------------------ pages
async function runsPage() {
  const runs = await getAll("/runs");
  return [section("Runs", table(["#id", "name", "kind", "status", "created", "last heartbeat"], runs.map((r) => [
    r.id, linkCell(`#/runs/${r.id}`, r.name), runKind(r),
    stateCell(r.status, r.stale, sinceCell(r.last_heartbeat_at)), when(r.created_at), sinceCell(r.last_heartbeat_at),
  ]), "no runs yet: hcsp league run presets/quickstart.toml starts one"))];
}

function exploitabilitySection(evaluations) {
  if (!evaluations.length) return null;
  return section("Exploitability", ...evaluations.map((e) => {
    const kinds = Object.entries((e.results || {}).kinds || {});
    const mirror = (e.results || {}).mirror;
    const rows = kinds.map(([kind, entry]) => {
      const seeds = (entry.seeds || []).filter((s) => s.report);
      const decisive = entry.decisive_rate_mean;
      return [kind, seeds.length, typeof decisive === "number"
        ? `${(100 * decisive).toFixed(1)}% ± ${(100 * (entry.decisive_rate_std || 0)).toFixed(1)}` : "–",
      ((entry.budget || {}).total || 0).toLocaleString("en")];
    });
    const rally = mirror && mirror.rally;
    const note = rally ? `mirror match: the serving team wins ${(100 * (1 - rally.side_out_rate)).toFixed(1)}% of points, `
      + `${rally.net_crossings_per_point.toFixed(2)} net crossings per point` : "mirror match not played yet";
    return el("div", {}, el("p", { class: "note" }, `evaluation ${e.id} of ${e.target}${e.finished_at ? "" : " (under way)"}; ${note}`),
      table(["exploiter kind", "#seeds done", "#decisive exploitability, mean ± spread", "#budget, env steps"], rows));
  }));
}

async function runPage(id) {
  const [run, populations, jobs, evaluations, replays] = await Promise.all([
    getJson(`/runs/${id}`), getAll(`/populations?run_id=${id}`), getJson(`/jobs?run_id=${id}&limit=${PAGE_SIZE}`),
    getAll(`/exploitability-evaluations?run_id=${id}`), getJson(`/replays?run_id=${id}&limit=${PAGE_SIZE}`),
  ]);
  const largest = populations.reduce((best, p) => (best === null || p.members.length > best.members.length ? p : best), null);
  return [
    section(`Run ${run.id}: ${run.name}`, facts([
      ["kind", runKind(run)], ["status", stateCell(run.status, run.stale, sinceCell(run.last_heartbeat_at))],
      ["created", when(run.created_at)], ["finished", when(run.finished_at) || "–"],
      ["last heartbeat", sinceCell(run.last_heartbeat_at)],
    ])),
    section("Populations", table(["#id", "population", "solver", "#members", "meta-strategy"], populations.map((p) => [
      p.id, linkCell(`#/populations/${p.id}`, p.name),
      p.solver, p.members.length, p.meta_strategy ? `iteration ${p.meta_strategy.iteration}` : "none yet",
    ]), "no populations in this run"),
    largest && largest.members.length > 1
      ? el("p", { class: "note" }, "its largest population's matrix: ", link(`#/populations/${largest.id}`, largest.name)) : null),
    exploitabilitySection(evaluations),
    section("Jobs", table(["#id", "kind", "state", "progress", "#steps/s", "#time left", "last heartbeat"], jobs.items.map((j) => [
      j.id, j.kind, stateCell(j.state, j.stale, duration(j.heartbeat_age_s)), progressCell(j),
      j.steps_per_s === null || j.steps_per_s === undefined ? "–" : Math.round(j.steps_per_s).toLocaleString("en"),
      duration(j.eta_s), j.state === "running" ? `${duration(j.heartbeat_age_s)} ago` : "–",
    ]), "no jobs in this run")),
    section("Replays", table(["#id", "point", "#seconds", "file"], replays.items.map((r) => [
      r.id, r.name, r.duration_s.toFixed(1), link(r.download_url, "MCAP"),
    ]), "no replays in this run")),
  ];
}

async function populationPage(id) {
  const population = await getJson(`/populations/${id}`);
  const run = await getJson(`/runs/${population.run_id}`);
  const heatmap = population.members.length > 1
    ? el("img", { id: "page-heatmap", alt: `win-rate heatmap of ${population.name}`, src: `/populations/${id}/matrix.png` })
    : el("p", { class: "note" }, "one member: no matrix to draw");
  return [
    section(`Population ${population.id}: ${population.name}`, facts([
      ["run", runLink(run)], ["solver", population.solver],
      ["meta-strategy", population.meta_strategy ? `iteration ${population.meta_strategy.iteration} (${population.meta_strategy.solver})` : "none yet"],
    ])),
    section("Members", el("p", { class: "note" }, "meta-strategy weight: the mixture this population's solver gave its members from the league's win-rate matrix"),
      table(["#", "policy", "meta-strategy weight"], population.members.map((m) => [
        m.position, linkCell(`#/policies/${m.policy_id}`, m.policy_name), m.weight === null ? "–" : weightCell(m.weight),
      ]))),
    section("Win-rate matrix (row against column)", heatmap),
  ];
}

async function policyPage(id) {
  const [policy, results] = await Promise.all([
    getJson(`/policies/${id}`), getJson(`/results?policy_id=${id}&limit=${PAGE_SIZE}`),
  ]);
  const run = await getJson(`/runs/${policy.run_id}`);
  const meta = policy.meta || {};
  const skills = Object.entries(meta.skills || {}).map(([key, path]) => `${key}: ${path}`);
  const refined = (meta.refined || []).map((r) => `${r.skill} (${r.key})`);
  return [
    section(`Policy ${policy.id}: ${policy.name}`, facts([
      ["run", runLink(run)], ["kind", policy.kind], ["stage", policy.stage ?? "–"], ["skill", policy.skill || "–"],
      ["league role", policy.league_role || "–"], ["checkpoint", policy.checkpoint_path || "–"],
      ["lineage", policy.lineage.length ? el("span", {}, ...policy.lineage.flatMap((p, k) => [k ? " ← " : "", link(`#/policies/${p.id}`, p.name)]))
        : "none (trained from scratch or built in)"],
      ["its own skills", skills.length ? skills.join("; ") : "the shipped ones"],
      ["refined skills in its pool", refined.length ? refined.join(", ") : "none"],
    ])),
    section("Results", table(["#id", "side A", "side B", "#W / D / L", "#A, draws as half [95%]", "#A, decisive [95%]", "when"],
      results.items.map((r) => [
        r.id, r.side_a.policy_id ? linkCell(`#/policies/${r.side_a.policy_id}`, r.side_a.name) : nameCell(r.side_a.name),
        r.side_b.policy_id ? linkCell(`#/policies/${r.side_b.policy_id}`, r.side_b.name) : nameCell(r.side_b.name),
        `${r.wins} / ${r.draws} / ${r.losses}`, rate(r.win_rate, r.ci95), rate(r.decisive_rate, r.decisive_ci95), when(r.created_at),
      ]), "no results of this policy yet")),
  ];
}

// ---------------------------------------------------------------------------------- routing
const ROUTES = [
  [/^#\/runs\/?$/, runsPage],
  [/^#\/runs\/(\d+)$/, runPage],
  [/^#\/populations\/(\d+)$/, populationPage],
  [/^#\/policies\/(\d+)$/, policyPage],
];

async function drawRoute() {
  const view = document.getElementById("page-view");
  const overview = document.getElementById("overview");
  const hash = location.hash;
  const route = ROUTES.find(([pattern]) => pattern.test(hash));
  for (const a of document.querySelectorAll("nav a")) a.classList.toggle("here", a.getAttribute("href") === (route ? hash.split("/").slice(0, 2).join("/") : "#/"));
  if (!route) {
    view.hidden = true;
    overview.hidden = false;
    return;
  }
  const [pattern, page] = route;
  const wanted = hash;
  try {
    const parts = await page(...hash.match(pattern).slice(1));
    if (location.hash !== wanted) return;  // another page was asked for meanwhile
    view.replaceChildren(...parts.filter(Boolean));
  } catch (error) {
    if (location.hash !== wanted) return;
    view.replaceChildren(section("Not found", el("p", { class: "problem" }, error.message), el("p", {}, link("#/", "back to the overview"))));
  }
  overview.hidden = true;
  view.hidden = false;
}

window.addEventListener("hashchange", drawRoute);
drawRoute();
setInterval(() => { if (location.hash && location.hash !== "#/") drawRoute(); }, REFRESH_MS);
