// The training-run viewer (/ui/runs): a run folder's metrics.jsonl curves, polled so they grow
// while `agent train` writes them.
"use strict";

const $ = (id) => document.getElementById(id);
const METRICS_POLL_MS = 1000;
const RUNS_POLL_MS = 5000;
// Curves ticked by default when a run has them (each cost channel is `ep_cost[i]`).
const DEFAULT_SERIES = [/^ep_return$/, /^ep_cost\[\d+\]$/, /^ep_len$/, /^success_rate$/, /^eval\.ep_return$/];

const state = {
  run: null,
  next: 0,
  rows: [], // every metrics line read, flattened to {name: number}
  charts: new Map(),
  series: [], // every numeric name seen, in order of appearance
  polling: false,
  generation: 0, // bumped on a run change, so a late reply of the old run is dropped
};

const token = () => $("token").value.trim();
const call = (path) => api("GET", path, undefined, token());

function say(message, ok = false) {
  $("status").textContent = message;
  $("status").className = ok ? "status ok" : "status";
}

// {"a": 1, "b": [2, 3], "c": {"d": 4}} → {"a": 1, "b[0]": 2, "b[1]": 3, "c.d": 4}
function flatten(value, prefix = "", out = {}) {
  if (typeof value === "number") out[prefix] = value;
  else if (Array.isArray(value)) value.forEach((v, i) => flatten(v, `${prefix}[${i}]`, out));
  else if (value && typeof value === "object") {
    for (const [k, v] of Object.entries(value)) flatten(v, prefix ? `${prefix}.${k}` : k, out);
  }
  return out;
}

async function loadRuns() {
  const { runs, truncated } = await call("/v1/runs");
  const select = $("run");
  const current = select.value || new URLSearchParams(location.search).get("run");
  const names = runs.map((r) => r.name);
  if (names.join("\n") !== [...select.options].map((o) => o.value).join("\n")) {
    select.replaceChildren(...names.map((n) => new Option(n, n)));
  }
  if (current && names.includes(current)) select.value = current;
  if (!runs.length) say("no runs yet: the runs folder has no subfolder with a metrics.jsonl");
  else if (truncated) say(`showing the first ${runs.length} runs by name`, true);
  if (select.value && select.value !== state.run) chooseRun(select.value);
}

function chooseRun(name) {
  state.run = name;
  state.next = 0;
  state.rows = [];
  state.series = [];
  state.generation += 1;
  for (const chart of state.charts.values()) chart.remove();
  state.charts.clear();
  $("series").replaceChildren(Object.assign(document.createElement("legend"), { textContent: "Curves shown" }));
  history.replaceState(null, "", "?run=" + encodeURIComponent(name));
  poll();
}

async function poll() {
  if (!state.run || state.polling) return;
  state.polling = true;
  const generation = state.generation;
  try {
    let more = true;
    while (more && generation === state.generation) {
      const page = await call(`/v1/runs/${encodeURIComponent(state.run)}/metrics?from=${state.next}`);
      if (generation !== state.generation) break;
      for (const line of page.lines) if (line) addRow(flatten(line));
      state.next = page.next;
      more = page.more;
    }
    $("lines").textContent = `${state.next} lines read`;
    if (generation === state.generation) say("", true);
  } catch (e) {
    say(`reading ${state.run}: ${e.message}`);
  } finally {
    state.polling = false;
  }
}

function addRow(row) {
  state.rows.push(row);
  const x = xOf(row, state.rows.length - 1);
  for (const [name, chart] of state.charts) chart.push(x, row[name]);
  for (const chart of state.charts.values()) chart.draw();
  // A curve first seen now is charted from every row read, this one included.
  for (const name of Object.keys(row)) {
    if (!state.series.includes(name)) addSeriesChoice(name);
  }
}

function xOf(row, index) {
  const v = row[$("x-axis").value];
  return Number.isFinite(v) ? v : index;
}

function addSeriesChoice(name) {
  state.series.push(name);
  const label = document.createElement("label");
  const tick = document.createElement("input");
  tick.type = "checkbox";
  tick.value = name;
  tick.checked = DEFAULT_SERIES.some((re) => re.test(name));
  tick.addEventListener("change", () => (tick.checked ? showSeries(name) : hideSeries(name)));
  label.append(tick, " " + name);
  $("series").append(label);
  if (tick.checked) showSeries(name);
}

function showSeries(name) {
  if (state.charts.has(name)) return;
  // Enough room for a long run's every epoch.
  const chart = new StripChart($("charts"), name, 100000);
  state.rows.forEach((row, i) => chart.push(xOf(row, i), row[name]));
  chart.draw();
  state.charts.set(name, chart);
}

function hideSeries(name) {
  state.charts.get(name)?.remove();
  state.charts.delete(name);
}

function redrawAll() {
  for (const name of [...state.charts.keys()]) {
    hideSeries(name);
    showSeries(name);
  }
}

$("token").value = sessionStorage.getItem("hardline-token") ?? "";
$("token").addEventListener("change", () => {
  sessionStorage.setItem("hardline-token", token());
  loadRuns().catch((e) => say("listing runs failed: " + e.message));
});
$("run").addEventListener("change", () => chooseRun($("run").value));
$("x-axis").addEventListener("change", redrawAll);

// For people and tests: points per curve, and lines read.
window.hardlineRuns = {
  run: () => state.run,
  lines: () => state.next,
  chartPoints: () => Object.fromEntries([...state.charts].map(([name, c]) => [name, c.points.length])),
};

loadRuns().catch((e) => say("listing runs failed: " + e.message + (token() ? "" : " (a token is needed?)")));
setInterval(() => loadRuns().catch((e) => say("listing runs failed: " + e.message)), RUNS_POLL_MS);
setInterval(poll, METRICS_POLL_MS);
