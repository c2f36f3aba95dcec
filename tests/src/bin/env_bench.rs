//! `env-bench`: steps/s of one env in process and over every transport, side by side.
//!
//! ```text
//! cargo build --release -p hardline-server -p hardline-client
//! target/release/env-bench [--env act-v0] [--config '{}'] [--seconds 2] [--runs 3]
//!                          [--batch 64] [--window 8] [--grpc ADDR --http ADDR]
//!                          [--modes floor,inproc,unary,batched,session,http]
//! ```
//!
//! Without `--grpc`/`--http` it starts the `env-server` binary that sits next to its own
//! executable on free loopback ports. Each figure is the median of `--runs` runs. `--modes`
//! picks the groups of rows to measure (all by default); `floor` is a 64-byte TCP ping-pong
//! between two threads of this process on loopback, the round trip no transport can beat.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use hardline_client::http::HttpClient;
use hardline_client::{BlockingClient, Client};
use hardline_envs::{Batch, EnvOutput, Registry, VecEnv};
use hardline_proto::v1 as pb;
use hardline_server::ServerProcess;
use serde_json::{json, Value};

struct Args {
    env: String,
    config: Value,
    seconds: f64,
    runs: usize,
    batch: usize,
    window: usize,
    grpc: Option<String>,
    http: Option<SocketAddr>,
    modes: Vec<String>,
}

const MODES: [&str; 6] = ["floor", "inproc", "unary", "batched", "session", "http"];

impl Args {
    fn wants(&self, mode: &str) -> bool {
        self.modes.iter().any(|m| m == mode)
    }
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        env: "act-v0".into(),
        config: json!({}),
        seconds: 2.0,
        runs: 3,
        batch: 64,
        window: 8,
        grpc: None,
        http: None,
        modes: MODES.map(String::from).into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut v = || it.next().ok_or(format!("{flag} needs a value"));
        let num = |s: String| s.parse::<f64>().map_err(|e| format!("{flag}: {e}"));
        match flag.as_str() {
            "--env" => a.env = v()?,
            "--config" => {
                a.config = serde_json::from_str(&v()?).map_err(|e| format!("--config: {e}"))?
            }
            "--seconds" => a.seconds = num(v()?)?,
            "--runs" => a.runs = num(v()?)? as usize,
            "--batch" => a.batch = num(v()?)? as usize,
            "--window" => a.window = num(v()?)? as usize,
            "--grpc" => a.grpc = Some(v()?),
            "--http" => a.http = Some(v()?.parse().map_err(|e| format!("--http: {e}"))?),
            "--modes" => {
                a.modes = v()?.split(',').map(str::to_string).collect();
                if let Some(m) = a.modes.iter().find(|m| !MODES.contains(&m.as_str())) {
                    return Err(format!("--modes: unknown mode {m} (known: {MODES:?})"));
                }
            }
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(a)
}

/// One run: env-steps per second and, where each call is timed, its latencies.
struct Run {
    steps_per_sec: f64,
    latencies: Vec<Duration>,
}

#[derive(Clone)]
struct Row {
    mode: &'static str,
    instances: usize,
    window: usize,
    steps_per_sec: f64,
    p50_us: Option<f64>,
    p99_us: Option<f64>,
}

fn percentile(sorted: &[Duration], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize].as_secs_f64() * 1e6
}

/// The median run of `runs` (by steps/s), with latency percentiles over all timed calls.
fn measure(
    mode: &'static str,
    instances: usize,
    window: usize,
    runs: usize,
    mut run: impl FnMut() -> Run,
) -> Row {
    let mut results: Vec<Run> = (0..runs).map(|_| run()).collect();
    results.sort_by(|a, b| a.steps_per_sec.total_cmp(&b.steps_per_sec));
    let median = results[results.len() / 2].steps_per_sec;
    let mut all: Vec<Duration> = results
        .iter()
        .flat_map(|r| r.latencies.iter().copied())
        .collect();
    all.sort();
    let (p50, p99) = if all.is_empty() {
        (None, None)
    } else {
        (Some(percentile(&all, 0.5)), Some(percentile(&all, 0.99)))
    };
    let row = Row {
        mode,
        instances,
        window,
        steps_per_sec: median,
        p50_us: p50,
        p99_us: p99,
    };
    eprintln!("  {mode:<26} {:>12.0} env-steps/s", row.steps_per_sec);
    row
}

/// Calls `step(t)` until `seconds` pass; each call advances `instances` env-steps.
fn timed(seconds: f64, instances: usize, time_each: bool, mut step: impl FnMut(usize)) -> Run {
    let (start, budget) = (Instant::now(), Duration::from_secs_f64(seconds));
    let (mut t, mut latencies) = (0, Vec::new());
    while start.elapsed() < budget {
        let before = Instant::now();
        for _ in 0..if time_each { 1 } else { 64 } {
            step(t);
            t += 1;
        }
        if time_each {
            latencies.push(before.elapsed());
        }
    }
    Run {
        steps_per_sec: (t * instances) as f64 / start.elapsed().as_secs_f64(),
        latencies,
    }
}

/// The `env-server` beside this binary, on free loopback ports (killed on drop).
fn spawn_server() -> Result<(ServerProcess, String, SocketAddr), String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let server = exe.with_file_name(format!("env-server{}", std::env::consts::EXE_SUFFIX));
    let s = ServerProcess::start(&server, &[])
        .map_err(|e| format!("{e:#} (build it: cargo build --release -p hardline-server)"))?;
    let (grpc, http) = (s.grpc_url(), s.http);
    Ok((s, grpc, http))
}

fn main() {
    if let Err(e) = run() {
        eprintln!("env-bench: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let a = parse_args()?;
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let (_server, grpc, http) = match (&a.grpc, a.http) {
        (Some(g), Some(h)) => (
            None,
            if g.contains("://") {
                g.clone()
            } else {
                format!("http://{g}")
            },
            h,
        ),
        (None, None) => {
            let (s, g, h) = spawn_server()?;
            (Some(s), g, h)
        }
        _ => return Err("give both --grpc and --http, or neither".into()),
    };
    let registry = Registry::builtin();
    let (s, runs, n, w) = (a.seconds, a.runs, a.batch, a.window);
    eprintln!(
        "env-bench: {} {} — {runs} runs × {s} s each",
        a.env, a.config
    );
    let mut rows = Vec::new();

    if a.wants("floor") {
        let mut pingpong = PingPong::start().map_err(|x| e(&x))?;
        rows.push(measure("loopback TCP ping-pong", 1, 1, runs, || {
            timed(s, 1, true, |_| pingpong.round_trip())
        }));
    }

    // In process: one instance through the Env trait, and a VecEnv of `batch`.
    let mut env = registry.make(&a.env, &a.config).map_err(|x| e(&x))?;
    let spec = env.spec().clone();
    let (mut obs, mut costs, mut info) = (
        vec![0.0; spec.obs_dim()],
        vec![0.0; spec.num_costs()],
        vec![0.0; spec.num_info()],
    );
    env.reset(
        Some(0),
        EnvOutput {
            obs: &mut obs,
            costs: &mut costs,
            info: &mut info,
        },
    )
    .map_err(|x| e(&x))?;
    let singles: Vec<Vec<f32>> = (0..17)
        .map(|t| spec.action_space.cycled_actions(t, 1))
        .collect();
    let inproc = a.wants("inproc");
    rows.extend(inproc.then(|| {
        measure("in-process Env", 1, 1, runs, || {
            timed(s, 1, false, |t| {
                let r = env
                    .step(
                        &singles[t % 17],
                        EnvOutput {
                            obs: &mut obs,
                            costs: &mut costs,
                            info: &mut info,
                        },
                    )
                    .unwrap();
                if r.done() {
                    env.reset(
                        None,
                        EnvOutput {
                            obs: &mut obs,
                            costs: &mut costs,
                            info: &mut info,
                        },
                    )
                    .unwrap();
                }
            })
        })
    }));
    let mut vec_env = registry.make_vec(&a.env, &a.config, n).map_err(|x| e(&x))?;
    let mut batch = Batch::new(vec_env.spec(), n);
    vec_env.reset(Some(0), &mut batch).map_err(|x| e(&x))?;
    let actions: Vec<Vec<f32>> = (0..17)
        .map(|t| spec.action_space.cycled_actions(t, n))
        .collect();
    rows.extend(inproc.then(|| {
        measure("in-process VecEnv", n, 1, runs, || {
            timed(s, n, false, |t| {
                vec_env.step(&actions[t % 17], &mut batch).unwrap()
            })
        })
    }));

    // gRPC unary: one instance a call (timed), then `batch` instances a call.
    let mut client = BlockingClient::connect(&grpc).map_err(|x| e(&x))?;
    let one = client
        .make(&a.env, &a.config, 1, Some(0))
        .map_err(|x| e(&x))?;
    client.reset(&one.id, None).map_err(|x| e(&x))?;
    rows.extend(a.wants("unary").then(|| {
        measure("gRPC unary Step", 1, 1, runs, || {
            timed(s, 1, true, |t| {
                drop(client.step(&one.id, &singles[t % 17], 1).unwrap())
            })
        })
    }));
    let many = client
        .make(&a.env, &a.config, n, Some(0))
        .map_err(|x| e(&x))?;
    client.reset(&many.id, None).map_err(|x| e(&x))?;
    rows.extend(a.wants("batched").then(|| {
        measure("gRPC unary Step, batched", n, 1, runs, || {
            timed(s, n, true, |t| {
                drop(client.step(&many.id, &actions[t % 17], n).unwrap())
            })
        })
    }));

    // The Session stream with a window of requests in flight.
    let (async_client, runtime) = client.parts();
    let second = runtime
        .block_on(async_client.make(&a.env, &a.config, n, Some(1)))
        .map_err(|x| e(&x))?;
    runtime
        .block_on(async_client.reset(&second.id, None))
        .map_err(|x| e(&x))?;
    let modes: [(&'static str, usize, Vec<String>); 3] = [
        ("gRPC Session stream", 1, vec![one.id.clone()]),
        ("gRPC Session stream, batched", n, vec![many.id.clone()]),
        (
            "gRPC Session, 2 handles batched",
            n,
            vec![many.id.clone(), second.id.clone()],
        ),
    ];
    for (mode, instances, handles) in modes.into_iter().filter(|_| a.wants("session")) {
        rows.push(measure(mode, instances, w, runs, || {
            runtime.block_on(session_run(
                async_client.clone(),
                &handles,
                if instances == 1 { &singles } else { &actions },
                instances,
                w,
                s,
            ))
        }));
    }

    // HTTP JSON, one instance a call.
    let mut h = HttpClient::connect(http).map_err(|x| e(&x))?;
    let made = h
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": a.env, "config": a.config, "num_envs": 1})),
        )
        .map_err(|x| e(&x))?
        .json();
    let hid = made["handle"]
        .as_str()
        .ok_or(format!("HTTP make failed: {made}"))?
        .to_string();
    h.json(
        "POST",
        &format!("/v1/envs/{hid}/reset"),
        Some(&json!({"seed": 0})),
    )
    .map_err(|x| e(&x))?;
    let path = format!("/v1/envs/{hid}/step");
    let bodies: Vec<Vec<u8>> = (0..17)
        .map(|t| json!({"actions": [singles[t]]}).to_string().into_bytes())
        .collect();
    rows.extend(a.wants("http").then(|| {
        measure("HTTP JSON step", 1, 1, runs, || {
            timed(s, 1, true, |t| {
                let r = h.request("POST", &path, &bodies[t % 17]).unwrap();
                assert_eq!(r.status, 200);
            })
        })
    }));

    print_table(&rows);
    Ok(())
}

/// The floor: 64 bytes to an echo thread and back over loopback TCP (Nagle off on both ends).
struct PingPong {
    stream: std::net::TcpStream,
    buf: [u8; 64],
}

impl PingPong {
    fn start() -> std::io::Result<Self> {
        use std::io::{Read, Write};
        let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
        let addr = listener.local_addr()?;
        std::thread::spawn(move || {
            let Ok((mut peer, _)) = listener.accept() else {
                return;
            };
            let _ = peer.set_nodelay(true);
            let mut buf = [0u8; 64];
            while peer.read_exact(&mut buf).is_ok() && peer.write_all(&buf).is_ok() {}
        });
        let stream = std::net::TcpStream::connect(addr)?;
        stream.set_nodelay(true)?;
        Ok(Self {
            stream,
            buf: [7; 64],
        })
    }

    fn round_trip(&mut self) {
        use std::io::{Read, Write};
        self.stream.write_all(&self.buf).unwrap();
        self.stream.read_exact(&mut self.buf).unwrap();
    }
}

/// Keeps `window` Step requests in flight on one Session stream for `seconds`, spread round-robin
/// over `handles` (each of `instances` instances); the server runs different handles in parallel.
async fn session_run(
    mut client: Client,
    handles: &[String],
    plans: &[Vec<f32>],
    instances: usize,
    window: usize,
    seconds: f64,
) -> Run {
    use pb::session_request::Call;
    let mut session = client.session().await.unwrap();
    let requests: Vec<pb::StepRequest> = (0..17 * handles.len())
        .map(|t| {
            let actions = &plans[(t / handles.len()) % plans.len()];
            let handle = handles[t % handles.len()].clone();
            pb::StepRequest {
                handle,
                actions: Some(hardline_client::rows_tensor(actions, instances)),
            }
        })
        .collect();
    let (start, budget) = (Instant::now(), Duration::from_secs_f64(seconds));
    let (mut sent, mut done) = (0usize, 0usize);
    while start.elapsed() < budget || done < sent {
        while sent - done < window && start.elapsed() < budget {
            session
                .send(Call::Step(requests[sent % requests.len()].clone()))
                .await
                .unwrap();
            sent += 1;
        }
        let (_, reply) = session.recv().await.unwrap();
        reply.unwrap();
        done += 1;
    }
    Run {
        steps_per_sec: (done * instances) as f64 / start.elapsed().as_secs_f64(),
        latencies: vec![],
    }
}

fn print_table(rows: &[Row]) {
    let baseline = |instances: usize| {
        rows.iter()
            .find(|r| r.mode.starts_with("in-process") && r.instances == instances)
            .map(|r| r.steps_per_sec)
    };
    println!("| mode | instances / message | window | env-steps/s | p50 µs | p99 µs | ratio to in-process |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let us = |v: Option<f64>| v.map(|v| format!("{v:.0}")).unwrap_or_else(|| "—".into());
    for r in rows {
        let ratio = baseline(r.instances)
            .map(|b| format!("{:.4}", r.steps_per_sec / b))
            .unwrap_or_else(|| "—".into());
        println!(
            "| {} | {} | {} | {:.0} | {} | {} | {} |",
            r.mode,
            r.instances,
            r.window,
            r.steps_per_sec,
            us(r.p50_us),
            us(r.p99_us),
            ratio
        );
    }
}
