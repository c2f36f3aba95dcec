//! `agent bench`: the same training run in process and over gRPC, timed side by side.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use hardline_envs::Registry;
use hardline_server::{serve, Auth, Limits, ServerConfig};

use crate::oracle::TrainEnv;
use crate::train::EpochMetrics;
use crate::{Algo, Config, Result, Trainer};

pub struct Options {
    pub envs: Vec<String>,
    pub algo: Algo,
    pub steps: u64,
    pub num_envs: usize,
    pub steps_per_epoch: usize,
    pub cost_limit: f64,
    /// An env-server to use instead of one served in process.
    pub server: Option<String>,
}

/// Serves an env-server on a loopback port in a background thread (its own one-worker tokio
/// runtime, so it competes with the learner the way a separate process on the same machine
/// would) and returns its URL. The server lives as long as the process.
pub fn start_local_server() -> Result<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .name("env-server".into())
        .spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .expect("a tokio runtime");
            rt.block_on(async move {
                let config = ServerConfig {
                    grpc_addr: "127.0.0.1:0".parse().expect("an address"),
                    http_addr: "127.0.0.1:0".parse().expect("an address"),
                    limits: Limits::default(),
                    auth: Auth::default(),
                };
                let bound = tx.clone();
                if let Err(e) = serve(
                    config,
                    move |b| {
                        let _ = bound.send(Ok(b.grpc));
                    },
                    std::future::pending(),
                )
                .await
                {
                    let _ = tx.send(Err(e.to_string()));
                }
            });
        })?;
    let addr = rx
        .recv_timeout(Duration::from_secs(30))
        .map_err(|_| anyhow::anyhow!("the in-process env-server did not bind within 30 s"))?
        .map_err(|e| anyhow::anyhow!("the in-process env-server failed: {e}"))?;
    Ok(format!("http://{addr}"))
}

/// What one timed run measured.
pub struct Timing {
    pub wall_s: f64,
    pub env_steps: u64,
    pub rollout_s: f64,
    pub update_s_per_epoch: f64,
    pub metrics: Vec<EpochMetrics>,
}

impl Timing {
    /// The metrics without their timings, for comparing two transports.
    pub fn untimed(&self) -> Vec<String> {
        self.metrics
            .iter()
            .map(|m| {
                let mut m = m.clone();
                (m.env_steps_per_s, m.rollout_time_s, m.update_time_s) = (0.0, 0.0, 0.0);
                serde_json::to_string(&m).expect("metrics serialise")
            })
            .collect()
    }
}

pub fn time(cfg: Config, env: Box<dyn TrainEnv>) -> Result<Timing> {
    let start = Instant::now();
    let mut t = Trainer::new(cfg, env)?;
    let metrics = t.train(None, |_| {})?;
    let wall_s = start.elapsed().as_secs_f64();
    let epochs = metrics.len().max(1) as f64;
    Ok(Timing {
        wall_s,
        env_steps: t.env_steps,
        rollout_s: metrics.iter().map(|m| m.rollout_time_s).sum(),
        update_s_per_epoch: metrics.iter().map(|m| m.update_time_s).sum::<f64>() / epochs,
        metrics,
    })
}

/// Runs the benchmark and prints a Markdown table on stdout.
pub fn run(o: &Options) -> Result<()> {
    let url = match &o.server {
        Some(u) => u.clone(),
        None => start_local_server()?,
    };
    println!(
        "{} · {} env steps per run · {} instances · {} steps per epoch · cost limit {}",
        o.algo.name(),
        o.steps,
        o.num_envs,
        o.steps_per_epoch,
        o.cost_limit
    );
    println!();
    println!("| env | transport | wall s | env-steps/s end to end | rollout env-steps/s | update s / epoch | same metrics |");
    println!("|---|---|---:|---:|---:|---:|---|");
    for id in &o.envs {
        let cfg = Config {
            env: id.clone(),
            algo: o.algo,
            cost_limits: vec![o.cost_limit],
            steps: o.steps,
            num_envs: o.num_envs,
            steps_per_epoch: o.steps_per_epoch,
            ..Config::default()
        };
        let local = Registry::builtin().make_vec(id, &cfg.env_config, o.num_envs)?;
        let a = time(cfg.clone(), Box::new(local))?;
        let remote = hardline_client::RemoteVecEnv::make(&url, id, &cfg.env_config, o.num_envs)?;
        let b = time(cfg, Box::new(remote))?;
        let same = if a.untimed() == b.untimed() {
            "yes"
        } else {
            "NO"
        };
        for (name, t) in [("in process", &a), ("gRPC", &b)] {
            println!(
                "| {id} | {name} | {:.1} | {:.0} | {:.0} | {:.3} | {same} |",
                t.wall_s,
                t.env_steps as f64 / t.wall_s,
                t.env_steps as f64 / t.rollout_s.max(1e-9),
                t.update_s_per_epoch,
            );
        }
    }
    Ok(())
}
