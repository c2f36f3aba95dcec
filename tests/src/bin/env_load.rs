//! `env-load`: N concurrent gRPC clients × M steps against one env-server, each client on its
//! own connection with its own handle; reports step latency (p50, p99), total env-steps/s,
//! whether every client's trajectory equals its lone in-process run bit for bit, and whether
//! the server counted exactly N × M steps (RELIABILITY.md's load figure).
//!
//! ```text
//! cargo build --release -p hardline-server -p hardline-tests --bin env-server --bin env-load
//! target/release/env-load [--clients 1000] [--steps 1000] [--env act-v0] [--threads 2]
//!                         [--grpc URL --http ADDR]
//! ```
//!
//! Without `--grpc`/`--http` it starts the `env-server` beside its own executable on free
//! loopback ports. Client `k` makes `act-v0` with `n_objects` 2, 4 or 6 (`k % 3`), resets with
//! seed `1000 + k` and steps the workspace's deterministic action sequence; every client
//! connects and makes its handle before any steps, so all N step at once. Exit status 1 when a
//! trajectory differs, a call fails, or the step count is off.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use hardline_client::http::HttpClient;
use hardline_client::Client;
use hardline_envs::{Batch, Registry, VecEnv};
use hardline_proto::tensor;
use hardline_server::ServerProcess;
use serde_json::{json, Value};

struct Args {
    clients: usize,
    steps: usize,
    env: String,
    threads: usize,
    grpc: Option<String>,
    http: Option<SocketAddr>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        clients: 1000,
        steps: 1000,
        env: "act-v0".into(),
        threads: 2,
        grpc: None,
        http: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut v = || it.next().ok_or(format!("{flag} needs a value"));
        let num = |s: String| s.parse::<usize>().map_err(|e| format!("{flag}: {e}"));
        match flag.as_str() {
            "--clients" => a.clients = num(v()?)?.max(1),
            "--steps" => a.steps = num(v()?)?.max(1),
            "--env" => a.env = v()?,
            "--threads" => a.threads = num(v()?)?.max(1),
            "--grpc" => a.grpc = Some(v()?),
            "--http" => a.http = Some(v()?.parse().map_err(|e| format!("--http: {e}"))?),
            "--help" | "-h" => {
                println!("env-load [--clients N] [--steps M] [--env ID] [--threads T] [--grpc URL --http ADDR]");
                std::process::exit(0);
            }
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(a)
}

/// Client `k`'s config: `act-v0` varies its car count; other ids take their defaults.
fn config(env: &str, k: usize) -> Value {
    if env == "act-v0" {
        json!({"n_objects": 2 + (k % 3) * 2})
    } else {
        json!({})
    }
}

/// FNV-1a over the bits of a step's observation, reward, costs and end flags.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct Digest(u64);

impl Digest {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn byte(&mut self, b: u8) {
        self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    fn floats(&mut self, v: &[f32]) {
        for x in v {
            for b in x.to_bits().to_le_bytes() {
                self.byte(b);
            }
        }
    }
    fn flags(&mut self, v: &[bool]) {
        for &f in v {
            self.byte(f as u8);
        }
    }
}

/// The lone in-process run of client `k`.
fn lone_run(env: &str, k: usize, steps: usize) -> Result<Digest, String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let mut local = Registry::builtin()
        .make_vec(env, &config(env, k), 1)
        .map_err(|x| e(&x))?;
    let mut b = Batch::new(local.spec(), 1);
    let mut d = Digest::new();
    local
        .reset(Some(1000 + k as u64), &mut b)
        .map_err(|x| e(&x))?;
    d.floats(&b.obs);
    let dim = local.spec().action_dim();
    for t in 0..steps {
        let a = vec![hardline_tests::action(t, 0); dim];
        local.step(&a, &mut b).map_err(|x| e(&x))?;
        d.floats(&b.obs);
        d.floats(&b.rewards);
        d.floats(&b.costs);
        d.flags(&b.terminated);
        d.flags(&b.truncated);
    }
    Ok(d)
}

/// What one client saw: its digest and each step's latency, microseconds.
struct Seen {
    digest: Digest,
    latencies_us: Vec<u32>,
}

async fn client(
    url: String,
    env: String,
    k: usize,
    steps: usize,
    start: Arc<tokio::sync::Barrier>,
) -> Result<Seen, String> {
    let e = |x: &dyn std::fmt::Display| format!("client {k}: {x}");
    let mut c = Client::connect(&url).await.map_err(|x| e(&x))?;
    let h = c
        .make(&env, &config(&env, k), 1, None)
        .await
        .map_err(|x| e(&x))?;
    let dim = h.spec.action_dim();
    start.wait().await;
    let mut d = Digest::new();
    let r = c
        .reset(&h.id, Some(1000 + k as u64))
        .await
        .map_err(|x| e(&x))?;
    let obs = |t: &Option<hardline_proto::v1::Tensor>| {
        tensor::decode(t.as_ref().ok_or("a tensor is missing")?)
    };
    d.floats(&obs(&r.observations).map_err(|x| e(&x))?);
    let mut latencies_us = Vec::with_capacity(steps);
    for t in 0..steps {
        let a = vec![hardline_tests::action(t, 0); dim];
        let t0 = Instant::now();
        let r = c.step(&h.id, &a, 1).await.map_err(|x| e(&x))?;
        latencies_us.push(t0.elapsed().as_micros().min(u32::MAX as u128) as u32);
        d.floats(&obs(&r.observations).map_err(|x| e(&x))?);
        d.floats(&obs(&r.rewards).map_err(|x| e(&x))?);
        d.floats(&obs(&r.costs).map_err(|x| e(&x))?);
        d.flags(&r.terminated);
        d.flags(&r.truncated);
    }
    c.close(&h.id).await.map_err(|x| e(&x))?;
    Ok(Seen {
        digest: d,
        latencies_us,
    })
}

/// `hardline_env_steps_total{env_id="ID"}` from `/metrics` (0 before the first step).
fn steps_counted(http: SocketAddr, env: &str) -> Result<u64, String> {
    let mut c = HttpClient::connect(http).map_err(|e| e.to_string())?;
    let r = c
        .request("GET", "/metrics", b"")
        .map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&r.body);
    let key = format!("hardline_env_steps_total{{env_id=\"{env}\"}} ");
    text.lines()
        .find_map(|l| l.strip_prefix(&key))
        .map_or(Ok(0), |v| v.trim().parse())
        .map_err(|e| format!("{key}: {e}"))
}

/// CPU time of process `pid` so far (user, system) and its context switches (voluntary,
/// involuntary), from `/proc`; `None` where `/proc` is not Linux's.
#[derive(Clone, Copy, Default)]
struct Usage {
    user_s: f64,
    system_s: f64,
    voluntary: u64,
    involuntary: u64,
}

fn usage(pid: &str) -> Option<Usage> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name, which may itself hold spaces.
    let rest: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of proc(5), 12 and 13 after the name; the clock
    // tick is 100 Hz on every Linux this runs on (sysconf(_SC_CLK_TCK)).
    let ticks = |i: usize| rest.get(i)?.parse::<f64>().ok().map(|t| t / 100.0);
    // Context switches are counted per thread: sum them over the process's threads.
    let (mut voluntary, mut involuntary) = (0, 0);
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let status = std::fs::read_to_string(task.path().join("status")).unwrap_or_default();
        let field = |key: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(key))
                .and_then(|v| v.trim().parse::<u64>().ok())
                .unwrap_or(0)
        };
        voluntary += field("voluntary_ctxt_switches:");
        involuntary += field("nonvoluntary_ctxt_switches:");
    }
    Some(Usage {
        user_s: ticks(11)?,
        system_s: ticks(12)?,
        voluntary,
        involuntary,
    })
}

/// "server CPU … µs/step" for the stepping phase, per side.
fn cpu_line(who: &str, before: Option<Usage>, after: Option<Usage>, steps: usize) -> String {
    match (before, after) {
        (Some(b), Some(a)) => {
            let per = |x: f64| x * 1e6 / steps.max(1) as f64;
            format!(
                "{who} CPU {:.1} µs/step (user {:.1}, system {:.1}), context switches {:.2}/step \
                 (voluntary {:.2}, involuntary {:.2})",
                per(a.user_s - b.user_s + a.system_s - b.system_s),
                per(a.user_s - b.user_s),
                per(a.system_s - b.system_s),
                (a.voluntary + a.involuntary - b.voluntary - b.involuntary) as f64 / steps as f64,
                (a.voluntary - b.voluntary) as f64 / steps as f64,
                (a.involuntary - b.involuntary) as f64 / steps as f64,
            )
        }
        _ => format!("{who} CPU: not measured (no /proc for it)"),
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    match run() {
        Ok(true) => {}
        Ok(false) => std::process::exit(1),
        Err(e) => {
            eprintln!("env-load: {e}");
            std::process::exit(1);
        }
    }
}

fn run() -> Result<bool, String> {
    let a = parse_args()?;
    let (server, grpc, http) = match (&a.grpc, a.http) {
        (Some(g), Some(h)) => (None, g.clone(), h),
        (None, None) => {
            let exe = std::env::current_exe().map_err(|e| e.to_string())?;
            let bin = exe.with_file_name(format!("env-server{}", std::env::consts::EXE_SUFFIX));
            let s = ServerProcess::start(&bin, &[]).map_err(|e| {
                format!("{e:#} (build it: cargo build --release -p hardline-server)")
            })?;
            let (g, h) = (s.grpc_url(), s.http);
            (Some(s), g, h)
        }
        _ => return Err("give both --grpc and --http, or neither".into()),
    };
    eprintln!(
        "env-load: {} clients × {} steps of {} against {grpc}",
        a.clients, a.steps, a.env
    );
    let counted_before = steps_counted(http, &a.env)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(a.threads)
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let load_before = loadavg();
    // The server's CPU is measured only where this process started it (its pid is known).
    let server_pid = server.as_ref().map(|s| s.pid().to_string());
    let server_usage = || server_pid.as_deref().and_then(usage);
    let (mut server_before, mut client_before) = (None, None);
    // Everyone connects and makes a handle, then all step at once.
    let barrier = Arc::new(tokio::sync::Barrier::new(a.clients + 1));
    let (seen, wall) = runtime.block_on(async {
        let tasks: Vec<_> = (0..a.clients)
            .map(|k| {
                tokio::spawn(client(
                    grpc.clone(),
                    a.env.clone(),
                    k,
                    a.steps,
                    barrier.clone(),
                ))
            })
            .collect();
        barrier.wait().await;
        server_before = server_usage();
        client_before = usage("self");
        let t0 = Instant::now();
        let mut seen = Vec::with_capacity(a.clients);
        for t in tasks {
            seen.push(t.await.map_err(|e| e.to_string())?);
        }
        Ok::<_, String>((seen, t0.elapsed()))
    })?;
    let (server_after, client_after) = (server_usage(), usage("self"));
    let load_after = loadavg();
    let counted = steps_counted(http, &a.env)? - counted_before;
    let mut latencies: Vec<u32> = Vec::with_capacity(a.clients * a.steps);
    let (mut matched, mut failed) = (0, 0);
    for (k, s) in seen.into_iter().enumerate() {
        match s {
            Ok(s) => {
                if s.digest == lone_run(&a.env, k, a.steps)? {
                    matched += 1;
                } else {
                    eprintln!("client {k}: trajectory differs from its lone run");
                }
                latencies.extend(s.latencies_us);
            }
            Err(e) => {
                failed += 1;
                if failed <= 5 {
                    eprintln!("{e}");
                }
            }
        }
    }
    latencies.sort_unstable();
    let pct = |p: f64| {
        latencies
            .get(((latencies.len().max(1) - 1) as f64 * p).round() as usize)
            .map_or(f64::NAN, |&us| us as f64 / 1e3)
    };
    let expected = (a.clients * a.steps) as u64;
    let steps_per_sec = latencies.len() as f64 / wall.as_secs_f64();
    println!(
        "clients {} × steps {}: {matched}/{} trajectories equal their lone runs, {failed} failed; \
         server counted {counted} steps (expected {expected}); wall {:.1} s, {:.0} env-steps/s; \
         step latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; loadavg before {load_before}, after {load_after}",
        a.clients,
        a.steps,
        a.clients,
        wall.as_secs_f64(),
        steps_per_sec,
        pct(0.5),
        pct(0.99),
        pct(1.0),
    );
    // Both sides' CPU over the stepping phase, per env-step (the client's includes its resets
    // and the digests, a few µs): whether many connections cost the server more per step.
    let steps_done = latencies.len();
    println!(
        "{}; {}",
        cpu_line("server", server_before, server_after, steps_done),
        cpu_line("client", client_before, client_after, steps_done)
    );
    Ok(matched == a.clients && failed == 0 && counted == expected)
}
