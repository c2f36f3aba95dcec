// The browser test of env-server's viewer pages (run by scripts/ui-test): headless Chromium
// from the system, driven by playwright-core, against a real env-server.
//
//   node ui-test.js MODULES_DIR ENV_SERVER_BINARY ARTEFACT_DIR
//
// /ui: picks act-v0, creates an instance, steps it, and checks that the frame changed (a hash
// of its pixels, read through a canvas) and that the charts received points; play/pause, the
// env's backup policy, the keyboard, snapshot/restore (the frame comes back) and the handles
// list with Close are exercised too. /ui/runs: a fixture run's curves are shown and grow when
// a line is appended to its metrics.jsonl. Then a server with --auth-tokens: the page works
// with the token typed in and lists only that tenant's handles. Screenshots go to ARTEFACT_DIR.
"use strict";

const path = require("path");
const fs = require("fs");
const os = require("os");
const { spawn } = require("child_process");
const readline = require("readline");

const [modules, serverBinary, artefacts] = process.argv.slice(2);
const { chromium } = require(path.join(modules, "node_modules", "playwright-core"));
const CHROMIUM = process.env.HARDLINE_CHROMIUM || "/usr/bin/chromium";
const STEP_TIMEOUT_MS = 15000;

function check(ok, message) {
  if (!ok) throw new Error("check failed: " + message);
  console.log("ok: " + message);
}

function metricsLine(epoch) {
  return JSON.stringify({
    epoch,
    env_steps: 512 * (epoch + 1),
    episodes: 10,
    ep_return: 100 + 10 * epoch,
    ep_cost: [5 - epoch * 0.5, 0.25],
    ep_len: 36,
    success_rate: 0.5 + epoch * 0.05,
  }) + "\n";
}

// Starts the server on free ports; resolves to the child and its HTTP address.
function startServer(extraArgs) {
  const child = spawn(
    serverBinary,
    ["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0", ...extraArgs],
    { stdio: ["ignore", "pipe", "inherit"] },
  );
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error("env-server did not print its addresses in 30 s")), 30000);
    child.on("exit", (code) => reject(new Error(`env-server exited early (${code})`)));
    readline.createInterface({ input: child.stdout }).on("line", (line) => {
      const m = /http=(\S+)/.exec(line);
      if (m) {
        clearTimeout(timer);
        resolve({ child, url: "http://" + m[1] });
      }
    });
  });
}

// A hash of the frame's pixels, drawn onto a canvas in the page (0 while no frame shows).
function framePixelHash(page) {
  return page.evaluate(() => {
    const img = document.getElementById("frame");
    if (!img.complete || img.naturalWidth === 0) return { width: 0, hash: 0 };
    const canvas = document.createElement("canvas");
    canvas.width = img.naturalWidth;
    canvas.height = img.naturalHeight;
    const c = canvas.getContext("2d");
    c.drawImage(img, 0, 0);
    const data = c.getImageData(0, 0, canvas.width, canvas.height).data;
    let hash = 2166136261;
    for (let i = 0; i < data.length; i++) hash = Math.imul(hash ^ data[i], 16777619) >>> 0;
    return { width: img.naturalWidth, hash };
  });
}

async function main() {
  const started = Date.now();
  fs.mkdirSync(artefacts, { recursive: true });
  const scratch = fs.mkdtempSync(path.join(os.tmpdir(), "hardline-ui-test-"));
  const runsDir = path.join(scratch, "runs");
  fs.mkdirSync(path.join(runsDir, "act-ppo"), { recursive: true });
  const metrics = path.join(runsDir, "act-ppo", "metrics.jsonl");
  fs.writeFileSync(metrics, metricsLine(0) + metricsLine(1) + metricsLine(2));

  const tokens = path.join(scratch, "tokens");
  fs.writeFileSync(tokens, "alpha-secret alice\nbeta-secret bob\n");
  const server = await startServer(["--runs-dir", runsDir]);
  const authServer = await startServer(["--auth-tokens", tokens]);
  let browser;
  try {
    // `launch` gives the browser a fresh temporary profile of its own.
    browser = await chromium.launch({
      executablePath: CHROMIUM,
      headless: true,
      args: [
        "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
      ],
    });
    const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
    page.setDefaultTimeout(STEP_TIMEOUT_MS);
    const pageErrors = [];
    page.on("pageerror", (e) => pageErrors.push(String(e)));
    page.on("console", (m) => m.type() === "error" && pageErrors.push(m.text()));
    page.on("response", (r) => r.status() >= 400 && pageErrors.push(`${r.status()} from ${r.url()}`));

    // ---- /ui ----
    await page.goto(server.url + "/ui");
    await page.waitForSelector("#env option[value='act-v0']", { state: "attached" });
    await page.selectOption("#env", "act-v0");
    const config = JSON.parse(await page.inputValue("#config"));
    check(config.max_steps > 0, "the config is pre-filled with act-v0's default config");
    await page.selectOption("#policy", "random");
    await page.click("#create");
    await page.waitForFunction(() => window.hardlineUi.handle() !== null && window.hardlineUi.frames() >= 1);
    await page.waitForFunction(() => document.getElementById("frame").naturalWidth > 0);
    const first = await framePixelHash(page);
    check(first.width > 0, `a frame shows after Create (${first.width} px wide)`);

    // A click while a step is in flight is dropped, so each waits for the one before.
    for (let i = 1; i <= 8; i++) {
      await page.click("#step");
      await page.waitForFunction((n) => window.hardlineUi.steps() >= n && !window.hardlineUi.busy(), i);
    }
    await page.waitForFunction(() => document.getElementById("frame").complete);
    const later = await framePixelHash(page);
    check(later.width > 0 && later.hash !== first.hash, "the frame changed after 8 steps");
    const points = await page.evaluate(() => window.hardlineUi.chartPoints());
    check(points["reward"] >= 8, `the reward chart received ${points["reward"]} points`);
    check(points["cost: ttc_10s"] >= 8 && points["cost: collision"] >= 8, "each cost channel's chart received points");
    check(Object.keys(points).filter((k) => k.startsWith("info: ")).length === 3, "three info keys are charted by default");

    // Play for a moment, then pause.
    await page.click("#play");
    await page.waitForFunction(() => window.hardlineUi.steps() >= 12);
    await page.click("#play");
    check((await page.textContent("#play")) === "Play", "Play/Pause toggles");
    await page.waitForFunction(() => !window.hardlineUi.busy()); // a step in flight lands first

    // The env's own backup policy (act-v0: brake), then the keyboard: a key press while paused
    // steps once.
    await page.selectOption("#policy", "backup:0");
    let before = await page.evaluate(() => window.hardlineUi.steps());
    await page.click("#step");
    await page.waitForFunction((n) => window.hardlineUi.steps() > n && !window.hardlineUi.busy(), before);
    check(true, "a step by the env's brake policy");
    await page.selectOption("#policy", "keyboard");
    await page.click("#frame"); // focus off the select, so arrows are the policy's
    before = await page.evaluate(() => window.hardlineUi.steps());
    await page.keyboard.down("ArrowUp");
    await page.waitForFunction((n) => window.hardlineUi.steps() > n && !window.hardlineUi.busy(), before);
    await page.keyboard.up("ArrowUp");
    check(true, "a key press while paused steps once");

    // Snapshot, step on, restore: the frame is the snapshot's again.
    await page.click("#snapshot");
    await page.waitForFunction(() => !document.getElementById("restore").disabled);
    const atSnapshot = await framePixelHash(page);
    await page.selectOption("#policy", "random");
    before = await page.evaluate(() => window.hardlineUi.steps());
    for (let i = 1; i <= 3; i++) {
      await page.click("#step");
      await page.waitForFunction((n) => window.hardlineUi.steps() >= n && !window.hardlineUi.busy(), before + i);
    }
    const moved = await framePixelHash(page);
    const framesBefore = await page.evaluate(() => window.hardlineUi.frames());
    await page.click("#restore");
    await page.waitForSelector("text=restored instance 0");
    await page.waitForFunction((n) => window.hardlineUi.frames() > n, framesBefore);
    await page.waitForFunction(() => document.getElementById("frame").complete);
    await new Promise((r) => setTimeout(r, 100)); // the new image decoded
    const restored = await framePixelHash(page);
    check(moved.hash !== atSnapshot.hash && restored.hash === atSnapshot.hash, "Restore brings back the snapshot's frame");

    // The handles list shows the handle.
    const handle = await page.evaluate(() => window.hardlineUi.handle());
    await page.waitForSelector(`#handles tr[data-handle='${handle}']`);
    check(true, "the live handles list shows the handle");
    await page.screenshot({ path: path.join(artefacts, "ui.png"), fullPage: true });

    // Close from the list: the handle leaves it and the viewer lets go of it.
    await page.click(`#handles tr[data-handle='${handle}'] button`);
    await page.waitForFunction(() => window.hardlineUi.handle() === null);
    await page.waitForSelector(`#handles tr[data-handle='${handle}']`, { state: "detached" });
    check(true, "Close in the handles list closes the handle");

    // ---- /ui/runs ----
    await page.goto(server.url + "/ui/runs");
    await page.waitForFunction(() => window.hardlineRuns.lines() === 3);
    let curves = await page.evaluate(() => window.hardlineRuns.chartPoints());
    check(curves["ep_return"] === 3, "the run's ep_return curve shows its 3 lines");
    check(curves["ep_cost[0]"] === 3 && curves["ep_cost[1]"] === 3, "each cost channel has a curve");
    fs.appendFileSync(metrics, metricsLine(3));
    // Half a line, as a writer caught mid-write leaves it: not shown until complete.
    fs.appendFileSync(metrics, metricsLine(4).slice(0, 20));
    await page.waitForFunction(() => window.hardlineRuns.lines() === 4);
    curves = await page.evaluate(() => window.hardlineRuns.chartPoints());
    check(curves["ep_return"] === 4, "an appended line reaches the curves; a half-written one waits");
    fs.appendFileSync(metrics, metricsLine(4).slice(20));
    await page.waitForFunction(() => window.hardlineRuns.lines() === 5);
    check(true, "the half-written line shows once complete");
    await page.screenshot({ path: path.join(artefacts, "runs.png"), fullPage: true });

    // ---- /ui with --auth-tokens: the token field, and only the tenant's handles ----
    const bobs = await fetch(authServer.url + "/v1/envs", {
      method: "POST",
      headers: { Authorization: "Bearer beta-secret", "Content-Type": "application/json" },
      body: JSON.stringify({ env_id: "act-v0" }),
    }).then((r) => r.json());
    check(typeof bobs.handle === "string", "bob made a handle on the server with auth");
    await page.goto(authServer.url + "/ui");
    await page.waitForSelector("#handles td:has-text('UNAUTHENTICATED')");
    check(true, "without a token the page says the server wants one");
    await page.fill("#token", "alpha-secret");
    await page.dispatchEvent("#token", "change");
    await page.waitForSelector("#env option[value='act-v0']", { state: "attached" });
    await page.selectOption("#env", "act-v0");
    await page.click("#create");
    await page.waitForFunction(() => window.hardlineUi.handle() !== null && !window.hardlineUi.busy());
    const alices = await page.evaluate(() => window.hardlineUi.handle());
    await page.click("#step");
    await page.waitForFunction(() => window.hardlineUi.steps() >= 1 && !window.hardlineUi.busy());
    await page.waitForSelector(`#handles tr[data-handle='${alices}']`);
    const listed = await page.$$eval("#handles tr[data-handle]", (rows) => rows.map((r) => r.dataset.handle));
    check(listed.length === 1 && listed[0] === alices, "with auth on, the list holds the tenant's handles only (not bob's)");
    pageErrors.splice(0, pageErrors.length, ...pageErrors.filter((e) => !/401/.test(e))); // the tokenless loads above

    check(pageErrors.length === 0, "no script errors on the pages" + (pageErrors.length ? ": " + pageErrors.join("; ") : ""));
    page.removeAllListeners();
    console.log(`ui-test passed in ${((Date.now() - started) / 1000).toFixed(1)} s; screenshots in ${artefacts}`);
  } catch (e) {
    // What the page said, and how it looked, when a check failed.
    const page = browser?.contexts()[0]?.pages()[0];
    if (page) {
      console.error("page status: " + (await page.textContent("#status").catch(() => "?")));
      await page.screenshot({ path: path.join(artefacts, "failure.png"), fullPage: true }).catch(() => {});
    }
    throw e;
  } finally {
    if (browser) await browser.close();
    server.child.kill("SIGTERM");
    authServer.child.kill("SIGTERM");
    fs.rmSync(scratch, { recursive: true, force: true });
  }
}

main().then(
  () => process.exit(0),
  (e) => {
    console.error("ui-test FAILED: " + (e.stack || e));
    process.exit(1);
  },
);
