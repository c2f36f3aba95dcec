//! `env-scale`: env-steps/s of one client stepping N instances spread over 1, 2 and 4
//! env-server processes (on this machine, so the figure is the spread's overhead, not a
//! speed-up), the cost of `--failover restore`'s checkpoints, and the time to recover from a
//! killed server (BENCHMARKS.md "Past one machine").
//!
//! ```text
//! cargo build --release -p hardline-server -p hardline-tests --bin env-server --bin env-scale
//! target/release/env-scale [--env act-v0] [--instances 64] [--steps 2000] [--rounds 3]
//! ```
//!
//! The servers are the `env-server` beside this executable, on 127.0.0.k. Each round measures
//! every configuration once, in turn (interleaved, so the machine's load falls on all alike);
//! the table gives each configuration's median over rounds. Recovery: four servers, the
//! stepping loop running, one server killed (SIGKILL); the time from the kill to the end of
//! the step that failed over (its instances re-made on the other three, their episodes lost),
//! against the median step.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hardline_client::discovery::SystemResolver;
use hardline_client::{ConnectOptions, FailoverOptions, FailoverVecEnv};
use hardline_envs::{Batch, VecEnv};
use hardline_server::ServerProcess;
use serde_json::json;

struct Args {
    env: String,
    instances: usize,
    steps: usize,
    rounds: usize,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        env: "act-v0".into(),
        instances: 64,
        steps: 2000,
        rounds: 3,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut v = || it.next().ok_or(format!("{flag} needs a value"));
        let num = |s: String| s.parse::<usize>().map_err(|e| format!("{flag}: {e}"));
        match flag.as_str() {
            "--env" => a.env = v()?,
            "--instances" => a.instances = num(v()?)?.clamp(4, 4096),
            "--steps" => a.steps = num(v()?)?.clamp(10, 10_000_000),
            "--rounds" => a.rounds = num(v()?)?.clamp(1, 100),
            "--help" | "-h" => {
                println!("env-scale [--env ID] [--instances N] [--steps S] [--rounds R]");
                std::process::exit(0);
            }
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(a)
}

fn server_binary() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    Ok(exe.with_file_name(format!("env-server{}", std::env::consts::EXE_SUFFIX)))
}

fn start(bin: &Path, k: usize) -> Result<ServerProcess, String> {
    ServerProcess::start_on(bin, [127, 0, 0, 1 + k as u8].into(), 0, &[])
        .map_err(|e| format!("{e:#} (build it: cargo build --release -p hardline-server)"))
}

fn spread<'a>(
    servers: impl IntoIterator<Item = &'a ServerProcess>,
    a: &Args,
    options: FailoverOptions,
) -> Result<FailoverVecEnv, String> {
    let targets: Vec<String> = servers.into_iter().map(ServerProcess::grpc_url).collect();
    FailoverVecEnv::make(
        &targets,
        &ConnectOptions {
            timeout: Some(Duration::from_secs(10)),
            ..ConnectOptions::default()
        },
        Box::new(SystemResolver),
        &a.env,
        &json!({}),
        a.instances,
        options,
    )
    .map_err(|e| e.to_string())
}

/// The workspace's deterministic actions for step `t`, in [-1, 1].
fn actions(n: usize, t: usize) -> Vec<f32> {
    (0..n)
        .map(|k| (((t * 7 + k * 3) % 11) as f32 - 5.0) / 5.0)
        .collect()
}

/// Env-steps per second of `steps` steps.
fn rate(env: &mut FailoverVecEnv, steps: usize) -> Result<f64, String> {
    let n = env.num_envs();
    let width = n * env.spec().action_dim();
    let mut batch = Batch::new(env.spec(), n);
    env.reset(Some(1), &mut batch).map_err(|e| e.to_string())?;
    let began = Instant::now();
    for t in 0..steps {
        env.step(&actions(width, t), &mut batch)
            .map_err(|e| e.to_string())?;
    }
    Ok((steps * n) as f64 / began.elapsed().as_secs_f64())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn run() -> Result<(), String> {
    let a = parse_args()?;
    let bin = server_binary()?;
    let servers: Vec<ServerProcess> = (0..4).map(|k| start(&bin, k)).collect::<Result<_, _>>()?;
    eprintln!(
        "env-scale: {} × {} for {} steps, {} rounds, load {} before",
        a.instances,
        a.env,
        a.steps,
        a.rounds,
        load()
    );
    let restore = FailoverOptions {
        restore_every: Some(100),
        ..FailoverOptions::default()
    };
    let configs: [(&str, usize, FailoverOptions); 4] = [
        ("1 server", 1, FailoverOptions::default()),
        ("2 servers", 2, FailoverOptions::default()),
        ("4 servers", 4, FailoverOptions::default()),
        ("4 servers, restore every 100", 4, restore),
    ];
    let mut rates = vec![vec![]; configs.len()];
    for round in 0..a.rounds {
        for (c, (name, k, options)) in configs.iter().enumerate() {
            let mut env = spread(&servers[..*k], &a, *options)?;
            let r = rate(&mut env, a.steps)?;
            eprintln!("round {round}: {name}: {r:.0} env-steps/s");
            rates[c].push(r);
        }
    }
    println!(
        "| servers | env-steps/s (median of {}) | vs 1 server |",
        a.rounds
    );
    println!("|---|---|---|");
    let one = median(rates[0].clone());
    for ((name, _, _), r) in configs.iter().zip(rates) {
        let m = median(r);
        println!("| {name} | {m:.0} | {:.2} |", m / one);
    }

    // Recovery from a killed server.
    let mut recoveries = vec![];
    let mut medians = vec![];
    for _ in 0..a.rounds {
        let mut live: Vec<Option<ServerProcess>> = (0..4)
            .map(|k| start(&bin, k + 4).map(Some))
            .collect::<Result<_, _>>()?;
        let mut env = spread(live.iter().flatten(), &a, FailoverOptions::default())?;
        let n = env.num_envs();
        let width = n * env.spec().action_dim();
        let mut batch = Batch::new(env.spec(), n);
        env.reset(Some(1), &mut batch).map_err(|e| e.to_string())?;
        let mut steps = vec![];
        for t in 0..200 {
            let began = Instant::now();
            env.step(&actions(width, t), &mut batch)
                .map_err(|e| e.to_string())?;
            steps.push(began.elapsed().as_secs_f64());
        }
        let killed = Instant::now();
        drop(live[1].take());
        env.step(&actions(width, 200), &mut batch)
            .map_err(|e| e.to_string())?;
        recoveries.push(killed.elapsed().as_secs_f64());
        medians.push(median(steps));
        let lost = batch.lost.iter().filter(|&&l| l).count();
        if lost != a.instances / 4 {
            return Err(format!(
                "{lost} instances reported lost, expected {}",
                a.instances / 4
            ));
        }
    }
    println!();
    println!(
        "recovery from a killed server (of 4, {} instances lost): {:.1} ms (median of {}), a \
         step {:.2} ms; load {} after",
        a.instances / 4,
        median(recoveries) * 1e3,
        a.rounds,
        median(medians) * 1e3,
        load()
    );
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!("env-scale: {e}");
        std::process::exit(1);
    }
}
