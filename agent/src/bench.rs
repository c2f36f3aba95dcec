//! `agent bench`: the same training run in process and over gRPC, timed side by side.

use std::time::Instant;

use hardline_algos::shield::ShieldKind;
use hardline_algos::{Config, Constraint, EpochMetrics, Result, Trainer};
use hardline_envs::{QueryVecEnv, Registry};

pub struct Options {
    pub envs: Vec<String>,
    pub algo: String,
    pub steps: u64,
    pub num_envs: usize,
    pub steps_per_epoch: usize,
    pub cost_limit: f64,
    /// An env-server to use instead of one served in process.
    pub server: Option<String>,
    /// The shield every run trains behind.
    pub shield: ShieldKind,
    /// `shield.issa_depth` (the issa shield's ask-ahead depth).
    pub issa_depth: usize,
}

/// What one timed run measured.
pub struct Timing {
    pub wall_s: f64,
    pub env_steps: u64,
    pub rollout_s: f64,
    pub update_s_per_epoch: f64,
    /// Off-policy: gradient steps per second of update time (`None` on-policy, whose
    /// passes are not single gradient steps).
    pub gradient_steps_per_s: Option<f64>,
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

pub fn time(cfg: Config, env: Box<dyn QueryVecEnv>) -> Result<Timing> {
    let off_policy = cfg.off_policy();
    let start = Instant::now();
    let (id, epochs) = (cfg.env.clone(), cfg.epochs());
    let mut t = Trainer::new(cfg, env)?;
    // Progress on stderr (the table goes to stdout): a run can take minutes.
    let metrics = t.train(None, |m| {
        eprintln!(
            "  {id}: epoch {}/{epochs}, {:.1} s so far",
            m.epoch + 1,
            start.elapsed().as_secs_f64()
        );
    })?;
    let wall_s = start.elapsed().as_secs_f64();
    let epochs = metrics.len().max(1) as f64;
    Ok(Timing {
        wall_s,
        env_steps: t.env_steps,
        rollout_s: metrics.iter().map(|m| m.rollout_time_s).sum(),
        update_s_per_epoch: metrics.iter().map(|m| m.update_time_s).sum::<f64>() / epochs,
        gradient_steps_per_s: off_policy.then(|| {
            metrics.iter().map(|m| m.policy_passes as f64).sum::<f64>()
                / metrics
                    .iter()
                    .map(|m| m.update_time_s)
                    .sum::<f64>()
                    .max(1e-9)
        }),
        metrics,
    })
}

/// Runs the benchmark and prints a Markdown table on stdout.
pub fn run(o: &Options) -> Result<()> {
    let url = match &o.server {
        Some(u) => u.clone(),
        // Served for the rest of the process, on its own one-worker runtime.
        None => hardline_server::LocalServer::start()?.detach(),
    };
    println!(
        "{} · {} env steps per run · {} instances · {} steps per epoch · cost limit {} · shield {}",
        o.algo,
        o.steps,
        o.num_envs,
        o.steps_per_epoch,
        o.cost_limit,
        serde_json::to_value(o.shield)?
    );
    println!();
    println!("| env | transport | wall s | env-steps/s end to end | rollout env-steps/s | update s / epoch | gradient steps/s | same metrics |");
    println!("|---|---|---:|---:|---:|---:|---:|---|");
    for id in &o.envs {
        let mut cfg = Config {
            env: id.clone(),
            algo: o.algo.clone(),
            constraints: vec![Constraint::on_channel(0, o.cost_limit)],
            steps: o.steps,
            num_envs: o.num_envs,
            ..Config::default()
        };
        cfg.on_policy.steps_per_epoch = o.steps_per_epoch;
        cfg.off_policy.steps_per_epoch = o.steps_per_epoch;
        cfg.dqn.steps_per_epoch = o.steps_per_epoch;
        // The off-policy warm-up is cut to a quarter of the run so that a short benchmark
        // times gradient steps (SAC's default warm-up, 10,000 steps, is longer than most).
        cfg.off_policy.warmup_steps = cfg.off_policy.warmup_steps.min(o.steps / 4);
        cfg.dqn.learning_starts = cfg.dqn.learning_starts.min(o.steps / 4);
        cfg.shield.kind = o.shield;
        cfg.shield.issa_depth = o.issa_depth;
        let local = Registry::builtin().make_vec(id, &cfg.env_config, o.num_envs)?;
        eprintln!("{id} in process");
        let a = time(cfg.clone(), Box::new(local))?;
        let remote = hardline_client::RemoteVecEnv::make(&url, id, &cfg.env_config, o.num_envs)?;
        eprintln!("{id} over gRPC");
        let b = time(cfg, Box::new(remote))?;
        let same = if a.untimed() == b.untimed() {
            "yes"
        } else {
            "NO"
        };
        for (name, t) in [("in process", &a), ("gRPC", &b)] {
            println!(
                "| {id} | {name} | {:.1} | {:.0} | {:.0} | {:.3} | {} | {same} |",
                t.wall_s,
                t.env_steps as f64 / t.wall_s,
                t.env_steps as f64 / t.rollout_s.max(1e-9),
                t.update_s_per_epoch,
                t.gradient_steps_per_s
                    .map_or("—".to_string(), |g| format!("{g:.0}")),
            );
        }
    }
    Ok(())
}
