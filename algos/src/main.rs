//! `agent`: trains and evaluates the on-policy safe-RL agents on hardline environments.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hardline_algos::nets::ActorCritic;
use hardline_algos::oracle::TrainEnv;
use hardline_algos::train::norm_from;
use hardline_algos::{evaluate, set_threads, Algo, Config, Trainer};
use hardline_envs::{Registry, VecEnv};
use serde_json::Value;

#[derive(Parser)]
#[command(
    name = "agent",
    about = "On-policy safe-RL agents for hardline environments"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Trains an agent and writes config.json, metrics.jsonl and checkpoint.safetensors.
    Train(TrainArgs),
    /// Evaluates a trained run.
    Eval(EvalArgs),
    /// Lists the registered environments.
    Envs,
}

#[derive(Parser)]
struct TrainArgs {
    #[arg(long)]
    env: Option<String>,
    /// The env's config as JSON.
    #[arg(long)]
    env_config: Option<String>,
    #[arg(long, value_enum)]
    algo: Option<Algo>,
    /// Cost limit per constrained channel; repeat (or comma-separate) for several channels.
    #[arg(long, value_delimiter = ',')]
    cost_limit: Vec<f64>,
    #[arg(long)]
    steps: Option<u64>,
    #[arg(long)]
    num_envs: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    steps_per_epoch: Option<usize>,
    /// A JSON file with any of the config's keys (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// `key=value` overrides of single config keys (value as JSON), e.g. `--set minibatch=256`.
    #[arg(long = "set")]
    set: Vec<String>,
    /// Train on instances of env-server(s) instead of in process; repeat to spread the
    /// instances over several servers.
    #[arg(long)]
    server: Vec<String>,
    /// Threads of candle's CPU kernels.
    #[arg(long)]
    threads: Option<usize>,
    /// Run folder; default runs/<env>-<algo>-<seed>.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Parser)]
struct EvalArgs {
    #[arg(long)]
    run: PathBuf,
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    #[arg(long)]
    deterministic: bool,
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    #[arg(long, default_value_t = 8)]
    num_envs: usize,
    #[arg(long)]
    server: Option<String>,
}

fn resolve(args: &TrainArgs) -> anyhow::Result<Config> {
    let mut value = match &args.config {
        Some(path) => serde_json::from_str(
            &std::fs::read_to_string(path).with_context(|| format!("reading {path:?}"))?,
        )
        .with_context(|| format!("parsing {path:?}"))?,
        None => serde_json::to_value(Config::default())?,
    };
    let obj = value
        .as_object_mut()
        .context("the config file must hold a JSON object")?;
    let mut put = |k: &str, v: Value| {
        obj.insert(k.to_string(), v);
    };
    if let Some(v) = &args.env {
        put("env", v.clone().into());
    }
    if let Some(v) = &args.env_config {
        put(
            "env_config",
            serde_json::from_str(v).context("--env-config")?,
        );
    }
    if let Some(v) = args.algo {
        put("algo", serde_json::to_value(v)?);
    }
    if !args.cost_limit.is_empty() {
        put("cost_limits", serde_json::to_value(&args.cost_limit)?);
    }
    if let Some(v) = args.steps {
        put("steps", v.into());
    }
    if let Some(v) = args.num_envs {
        put("num_envs", v.into());
    }
    if let Some(v) = args.seed {
        put("seed", v.into());
    }
    if let Some(v) = args.steps_per_epoch {
        put("steps_per_epoch", v.into());
    }
    if let Some(v) = args.threads {
        put("threads", v.into());
    }
    for kv in &args.set {
        let (k, v) = kv.split_once('=').context("--set wants key=value")?;
        let v = serde_json::from_str(v).unwrap_or_else(|_| Value::String(v.to_string()));
        put(k, v);
    }
    let cfg: Config = serde_json::from_value(value).context("invalid config")?;
    cfg.validate()?;
    Ok(cfg)
}

fn make_env(cfg: &Config, servers: &[String]) -> anyhow::Result<Box<dyn TrainEnv>> {
    match servers {
        [] => Ok(Box::new(Registry::builtin().make_vec(
            &cfg.env,
            &cfg.env_config,
            cfg.num_envs,
        )?)),
        [one] => Ok(Box::new(
            hardline_client::RemoteVecEnv::make(one, &cfg.env, &cfg.env_config, cfg.num_envs)
                .with_context(|| format!("making {} on {one}", cfg.env))?,
        )),
        many => {
            // Spread the instances over the servers as evenly as possible, in order.
            anyhow::ensure!(
                cfg.num_envs >= many.len(),
                "{} instances cannot be spread over {} servers",
                cfg.num_envs,
                many.len()
            );
            let mut parts: Vec<Box<dyn VecEnv>> = vec![];
            for (k, url) in many.iter().enumerate() {
                let n = cfg.num_envs / many.len() + usize::from(k < cfg.num_envs % many.len());
                parts.push(Box::new(
                    hardline_client::RemoteVecEnv::make(url, &cfg.env, &cfg.env_config, n)
                        .with_context(|| format!("making {} on {url}", cfg.env))?,
                ));
            }
            Ok(Box::new(hardline_algos::concat::ConcatVecEnv::new(parts)?))
        }
    }
}

fn fmt(v: f64) -> String {
    if v.is_nan() {
        "-".into()
    } else {
        format!("{v:.3}")
    }
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let cfg = resolve(&args)?;
    set_threads(cfg.threads);
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("runs/{}-{}-{}", cfg.env, cfg.algo.name(), cfg.seed))
    });
    let env = make_env(&cfg, &args.server)?;
    let epochs = cfg.epochs();
    let mut trainer = Trainer::new(cfg, env)?;
    let tty = std::io::stderr().is_terminal();
    trainer.train(Some(&out), |m| {
        let line = format!(
            "epoch {}/{epochs} steps {} return {} cost {} len {} λ {:?} kl {} steps/s {:.0} update {:.2}s",
            m.epoch + 1,
            m.env_steps,
            fmt(m.ep_return),
            m.ep_cost.iter().map(|c| fmt(*c)).collect::<Vec<_>>().join(","),
            fmt(m.ep_len),
            m.multipliers.iter().map(|l| (l * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            fmt(m.kl),
            m.env_steps_per_s,
            m.update_time_s,
        );
        if tty {
            eprint!("\r\x1b[2K{line}");
        } else {
            eprintln!("{line}");
        }
    })?;
    if tty {
        eprintln!();
    }
    println!("wrote {}", out.display());
    Ok(())
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let cfg: Config = serde_json::from_str(
        &std::fs::read_to_string(args.run.join("config.json")).context("reading config.json")?,
    )?;
    set_threads(cfg.threads);
    let eval_cfg = Config {
        num_envs: args.num_envs,
        ..cfg.clone()
    };
    let servers: Vec<String> = args.server.into_iter().collect();
    let mut env = make_env(&eval_cfg, &servers)?;
    let spec = env.spec().clone();
    let mut ac = ActorCritic::new(
        spec.obs_dim(),
        hardline_algos::nets::ActionKind::of(&spec.action_space)?,
        spec.num_costs(),
        &cfg.hidden,
        cfg.log_std_init,
        cfg.seed,
    )?;
    let extra = ac.load(&args.run.join("checkpoint.safetensors"))?;
    let norm = norm_from(&extra)?;
    let s = evaluate(
        &ac,
        norm.as_ref(),
        env.as_mut(),
        args.episodes,
        args.deterministic,
        args.seed,
    )?;
    let rate = |v: &[bool]| v.iter().filter(|b| **b).count() as f64 / v.len().max(1) as f64;
    let report = serde_json::json!({
        "episodes": s.len(),
        "return": s.mean_return(),
        "cost": (0..spec.num_costs()).map(|c| s.mean_cost(c)).collect::<Vec<_>>(),
        "cost_channels": spec.cost_channels,
        "length": hardline_algos::rollout::mean(&s.lengths.iter().map(|&l| l as f64).collect::<Vec<_>>()),
        "success_rate": rate(&s.successes),
        "collision_rate": rate(&s.collisions),
        "deterministic": args.deterministic,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Envs => {
            for e in Registry::builtin().entries() {
                println!("{:<18} {}", e.id, e.description);
            }
            Ok(())
        }
    }
}
