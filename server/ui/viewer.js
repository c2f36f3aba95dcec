// The environment viewer (/ui): make a handle, step it by a policy, the keyboard or by hand,
// and watch its frame and strip charts of reward, cost channels and info values.
"use strict";

const $ = (id) => document.getElementById(id);
const FRAME_SIDE = 420;
const HANDLES_POLL_MS = 2000;

const state = {
  envs: [],
  handle: null,
  spec: null,
  numEnvs: 1,
  steps: 0,
  episodeReturn: 0,
  episodes: 0,
  snapshot: null,
  timer: null,
  busy: false,
  frameUrl: null,
  frames: 0,
  charts: new Map(), // series name → StripChart
  keys: new Set(), // arrow and digit keys held
};

const token = () => $("token").value.trim();
const call = (method, path, body, accept) => api(method, path, body, token(), accept);

function say(message, ok = false) {
  $("status").textContent = message;
  $("status").className = ok ? "status ok" : "status";
}

// ---- the env list and the make form -------------------------------------------------------

async function loadEnvs() {
  const { envs } = await call("GET", "/v1/envs");
  state.envs = envs;
  const select = $("env");
  select.replaceChildren(
    ...envs.map((e) => new Option(e.env_id, e.env_id)),
  );
  const wanted = new URLSearchParams(location.search).get("env");
  if (wanted && envs.some((e) => e.env_id === wanted)) select.value = wanted;
  showEnv();
}

function showEnv() {
  const env = state.envs.find((e) => e.env_id === $("env").value);
  if (!env) return;
  $("env-description").textContent = env.description;
  $("config").value = JSON.stringify(env.default_config ?? {}, null, 2);
}

async function create() {
  let config;
  try {
    config = JSON.parse($("config").value || "{}");
  } catch (e) {
    say("the config is not JSON: " + e.message);
    return;
  }
  const body = {
    env_id: $("env").value,
    config,
    num_envs: Math.max(1, Number($("num-envs").value) || 1),
    seed: Number($("seed").value) || 0,
  };
  try {
    const made = await call("POST", "/v1/envs", body);
    watch(made.handle, made.spec, made.num_envs);
    await reset();
    say(`made ${made.handle} (${body.env_id}, ${made.num_envs} instance(s))`, true);
  } catch (e) {
    say("Make failed: " + e.message);
  }
  refreshHandles();
}

// ---- watching one handle ------------------------------------------------------------------

function watch(handle, spec, numEnvs) {
  pause();
  state.handle = handle;
  state.spec = spec;
  state.numEnvs = numEnvs;
  state.steps = 0;
  state.episodeReturn = 0;
  state.episodes = 0;
  state.snapshot = null;
  $("handle-id").textContent = handle;
  $("instance").max = String(numEnvs - 1);
  $("instance").value = "0";
  $("snapshot-note").textContent = "";
  for (const id of ["reset", "step", "play", "snapshot"]) $(id).disabled = false;
  $("restore").disabled = true;
  buildPolicyChoice(spec);
  buildInfoKeyChoice(spec.info_keys);
  buildCharts();
  $("keys-help").textContent = keyboardHelp(spec);
}

function detach(why) {
  pause();
  state.handle = null;
  for (const id of ["reset", "step", "play", "snapshot", "restore"]) $(id).disabled = true;
  $("handle-id").textContent = "";
  say(why);
}

function buildInfoKeyChoice(keys) {
  const box = $("info-keys");
  box.replaceChildren(box.querySelector("legend") ?? document.createElement("legend"));
  box.querySelector("legend").textContent = "Info keys charted";
  keys.forEach((key, i) => {
    const label = document.createElement("label");
    const tick = document.createElement("input");
    tick.type = "checkbox";
    tick.value = key;
    tick.checked = i < 3;
    tick.addEventListener("change", buildCharts);
    label.append(tick, " " + key);
    box.append(label);
  });
}

function chosenInfoKeys() {
  return [...$("info-keys").querySelectorAll("input:checked")].map((t) => t.value);
}

// Reward, every cost channel and the chosen info keys; a series already charted keeps its
// points.
function buildCharts() {
  const spec = state.spec;
  const wanted = [
    "reward",
    ...spec.cost_channels.map((c) => "cost: " + c),
    ...chosenInfoKeys().map((k) => "info: " + k),
  ];
  for (const [name, chart] of state.charts) {
    if (!wanted.includes(name)) {
      chart.remove();
      state.charts.delete(name);
    }
  }
  const parent = $("charts");
  for (const name of wanted) {
    if (!state.charts.has(name)) state.charts.set(name, new StripChart(parent, name));
  }
  // Keep the order of `wanted`.
  for (const name of wanted) parent.append(state.charts.get(name).box);
}

const shown = () => Math.min(Math.max(0, Number($("instance").value) || 0), state.numEnvs - 1);

function plotInfo(infos) {
  const row = infos?.[shown()];
  if (!row) return;
  for (const key of chosenInfoKeys()) state.charts.get("info: " + key)?.push(state.steps, row[key]);
}

async function reset() {
  if (!state.handle) return;
  const r = await call("POST", `/v1/envs/${state.handle}/reset`, {});
  state.episodeReturn = 0;
  for (const chart of state.charts.values()) chart.mark(state.steps);
  plotInfo(r.infos);
  drawCharts();
  await refreshFrame();
}

async function step() {
  if (!state.handle || state.busy) return;
  state.busy = true;
  try {
    const actions = await policyActions();
    const r = await call("POST", `/v1/envs/${state.handle}/step`, { actions });
    state.steps += 1;
    const i = shown();
    const reward = r.rewards[i];
    state.episodeReturn += reward ?? 0;
    state.charts.get("reward")?.push(state.steps, reward);
    state.spec.cost_channels.forEach((c, j) =>
      state.charts.get("cost: " + c)?.push(state.steps, r.costs[i]?.[j]),
    );
    plotInfo(r.infos);
    let line = `step ${state.steps} · episode return ${formatNumber(state.episodeReturn)}`;
    if (r.terminated[i] || r.truncated[i]) {
      state.episodes += 1;
      for (const chart of state.charts.values()) chart.mark(state.steps);
      line += r.terminated[i] ? " · terminated (auto-reset)" : " · truncated (auto-reset)";
      state.episodeReturn = 0;
    }
    $("episode").textContent = line + ` · episodes ended ${state.episodes}`;
    drawCharts();
    await refreshFrame();
  } catch (e) {
    pause();
    say("Step failed: " + e.message);
    if (/NOT_FOUND/.test(e.message)) detach("the handle is gone: " + e.message);
  } finally {
    state.busy = false;
  }
}

function drawCharts() {
  for (const chart of state.charts.values()) chart.draw();
}

async function refreshFrame() {
  // No cache answers an older frame: the request says no-store (see `api`), and so does the
  // server's reply.
  state.frames += 1;
  const url = `/v1/envs/${state.handle}/render.png?index=${shown()}&width=${FRAME_SIDE}&height=${FRAME_SIDE}`;
  try {
    const png = await call("GET", url, undefined, "blob");
    const previous = state.frameUrl;
    state.frameUrl = URL.createObjectURL(png);
    $("frame").src = state.frameUrl;
    if (previous) URL.revokeObjectURL(previous);
  } catch (e) {
    say("Render failed: " + e.message);
  }
}

function play() {
  if (state.timer) return pause();
  const rate = Math.min(60, Math.max(1, Number($("rate").value) || 10));
  state.timer = setInterval(step, 1000 / rate);
  $("play").textContent = "Pause";
}

function pause() {
  clearInterval(state.timer);
  state.timer = null;
  $("play").textContent = "Play";
}

async function snapshot() {
  try {
    const r = await call("POST", `/v1/envs/${state.handle}/snapshot`, { index: shown() });
    state.snapshot = { index: shown(), data: r.snapshot, step: state.steps };
    $("restore").disabled = false;
    $("snapshot-note").textContent = `snapshot of instance ${shown()} at step ${state.steps} (${Math.round((r.snapshot.length * 3) / 4)} bytes)`;
  } catch (e) {
    say("Snapshot failed: " + e.message);
  }
}

async function restore() {
  if (!state.snapshot) return;
  try {
    const { index, data, step } = state.snapshot;
    await call("POST", `/v1/envs/${state.handle}/restore`, { index, snapshot: data });
    for (const chart of state.charts.values()) chart.mark(state.steps);
    drawCharts();
    say(`restored instance ${index} to its state at step ${step}`, true);
    await refreshFrame();
  } catch (e) {
    say("Restore failed: " + e.message);
  }
}

// ---- policies -----------------------------------------------------------------------------

// One action row per instance. An env's own backup policy (its spec's `backup_policies`,
// e.g. act-v0's `brake`) is asked through Rollout: one step of it from each instance's state,
// which changes no state, and its first action is the one taken.
async function policyActions() {
  const policy = $("policy").value;
  if (policy.startsWith("backup:")) {
    const backup = Number(policy.slice("backup:".length));
    const indices = Array.from({ length: state.numEnvs }, (_, i) => i);
    const zero = Array(state.spec.action_dim).fill(0);
    const r = await call("POST", `/v1/envs/${state.handle}/rollout`, {
      indices,
      candidates: 1,
      horizon: 1,
      backup,
      include_backup: true,
      actions: indices.map(() => zero),
    });
    return r.plans.map((plan) => plan.candidates[1].actions[0] ?? zero);
  }
  return Array.from({ length: state.numEnvs }, () => policyAction());
}

function buildPolicyChoice(spec) {
  const select = $("policy");
  const previous = select.value;
  const options = [
    new Option("zero action", "zero"),
    new Option("random", "random"),
    new Option("keyboard", "keyboard"),
    ...spec.backup_policies.map((name, i) => new Option(`the env's ${name} policy`, "backup:" + i)),
  ];
  select.replaceChildren(...options);
  if (options.some((o) => o.value === previous)) select.value = previous;
}

// A bound JSON can carry: ±∞ travels as null; then ±1 stands in for it.
const bound = (v, fallback) => (Number.isFinite(v) ? v : fallback);

function policyAction() {
  const space = state.spec.action_space;
  const policy = $("policy").value;
  if (space?.discrete !== undefined) {
    const n = space.discrete;
    if (policy === "random") return [Math.floor(Math.random() * n)];
    if (policy === "keyboard") return [discreteKey(n)];
    return [0];
  }
  const box = space?.box ?? { low: [], high: [] };
  const dim = state.spec.action_dim;
  const low = (j) => bound(box.low[j], -1);
  const high = (j) => bound(box.high[j], 1);
  const zero = (j) => Math.min(high(j), Math.max(low(j), 0));
  return Array.from({ length: dim }, (_, j) => {
    if (policy === "random") return low(j) + Math.random() * (high(j) - low(j));
    if (policy === "keyboard") {
      const [up, down] = keyPair(j, dim);
      if (state.keys.has(up)) return high(j);
      if (state.keys.has(down)) return low(j);
    }
    return zero(j);
  });
}

// Dimension 0: ↑ its high, ↓ its low; dimension 1: → and ←. With one dimension → and ← drive
// it too.
function keyPair(j, dim) {
  if (j === 0) return dim === 1 && (state.keys.has("ArrowRight") || state.keys.has("ArrowLeft")) ? ["ArrowRight", "ArrowLeft"] : ["ArrowUp", "ArrowDown"];
  if (j === 1) return ["ArrowRight", "ArrowLeft"];
  return [null, null];
}

const DISCRETE_ARROWS = ["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown"];

function discreteKey(n) {
  for (const k of state.keys) {
    if (/^[0-9]$/.test(k)) return Math.min(Number(k), n - 1);
    const a = DISCRETE_ARROWS.indexOf(k);
    if (a >= 0) return Math.min(a, n - 1);
  }
  return 0;
}

function keyboardHelp(spec) {
  const space = spec.action_space;
  if (space?.discrete !== undefined) {
    return `Keyboard policy: digits 0–9 pick action 0–${space.discrete - 1}; ← → ↑ ↓ pick 0, 1, 2, 3; no key: action 0. While paused a key press steps once.`;
  }
  const dim = spec.action_dim;
  const first = dim === 1 ? "↑/→ its high, ↓/← its low" : "↑ its high, ↓ its low";
  const second = dim > 1 ? "; dimension 1: → high, ← low" : "";
  const rest = dim > 2 ? `; dimensions 2–${dim - 1} stay at 0` : "";
  return `Keyboard policy: dimension 0: ${first}${second}${rest}; no key: 0. While paused a key press steps once.`;
}

function isKeyForPolicy(key) {
  return key.startsWith("Arrow") || /^[0-9]$/.test(key);
}

document.addEventListener("keydown", (e) => {
  if ($("policy").value !== "keyboard" || !isKeyForPolicy(e.key)) return;
  if (e.target.matches("input, textarea, select")) return;
  e.preventDefault();
  const fresh = !state.keys.has(e.key);
  state.keys.add(e.key);
  if (fresh && !state.timer) step();
});
document.addEventListener("keyup", (e) => state.keys.delete(e.key));
window.addEventListener("blur", () => state.keys.clear());

// ---- the live handles ---------------------------------------------------------------------

async function refreshHandles() {
  let handles;
  try {
    ({ handles } = await call("GET", "/v1/handles"));
  } catch (e) {
    $("handles").tBodies[0].replaceChildren(row([`(${e.message})`]));
    return;
  }
  const rows = handles.map((h) => {
    const close = document.createElement("button");
    close.textContent = "Close";
    close.addEventListener("click", () => closeHandle(h.handle));
    const tr = row([h.handle.slice(0, 8) + "…", h.env_id, h.num_envs, Math.round(h.idle_ms / 1000) + " s", close]);
    tr.title = h.handle;
    tr.dataset.handle = h.handle;
    if (h.handle === state.handle) tr.className = "watched";
    return tr;
  });
  $("handles").tBodies[0].replaceChildren(...rows);
  if (state.handle && !handles.some((h) => h.handle === state.handle)) {
    detach("the watched handle is gone (closed, or reclaimed after idling)");
  }
}

function row(cells) {
  const tr = document.createElement("tr");
  for (const cell of cells) {
    const td = document.createElement("td");
    td.append(cell instanceof Node ? cell : String(cell));
    tr.append(td);
  }
  return tr;
}

async function closeHandle(handle) {
  try {
    await call("DELETE", `/v1/envs/${handle}`);
    if (handle === state.handle) detach(`closed ${handle}`);
  } catch (e) {
    say("Close failed: " + e.message);
  }
  refreshHandles();
}

// ---- wiring -------------------------------------------------------------------------------

$("token").value = sessionStorage.getItem("hardline-token") ?? "";
$("token").addEventListener("change", () => {
  sessionStorage.setItem("hardline-token", token());
  loadEnvs().catch((e) => say("listing envs failed: " + e.message));
  refreshHandles();
});
$("env").addEventListener("change", showEnv);
$("create").addEventListener("click", create);
$("reset").addEventListener("click", () => reset().catch((e) => say("Reset failed: " + e.message)));
$("step").addEventListener("click", step);
$("play").addEventListener("click", play);
$("snapshot").addEventListener("click", snapshot);
$("restore").addEventListener("click", restore);
$("instance").addEventListener("change", () => state.handle && refreshFrame());

// For people and tests: what the charts hold.
window.hardlineUi = {
  handle: () => state.handle,
  steps: () => state.steps,
  // A step (and its frame) is in flight; a Step click now is dropped.
  busy: () => state.busy,
  frames: () => state.frames,
  // Points each chart has received, by series.
  chartPoints: () => Object.fromEntries([...state.charts].map(([name, c]) => [name, c.received])),
};

loadEnvs().catch((e) => say("listing envs failed: " + e.message + (token() ? "" : " (a token is needed?)")));
refreshHandles();
setInterval(refreshHandles, HANDLES_POLL_MS);
