//! `agent`: trains, evaluates and benchmarks hardline's safe-RL learners, in process or on
//! env-servers.

use hardline_agent::bench;

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hardline_algos::certify;
use hardline_algos::constraint::Constraints;
use hardline_algos::eval::Policy;
use hardline_algos::nets::load_params;
use hardline_algos::shield::{Shield, ShieldKind};
use hardline_algos::train::norm_from;
use hardline_algos::{set_threads, Config, Constraint, Trainer};
use hardline_envs::{QueryVecEnv, Registry};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::Value;

#[derive(Parser)]
#[command(name = "agent", about = "Safe-RL agents for hardline environments")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Trains an agent; its folder gets config.json, metrics.jsonl, checkpoints and curves.png.
    Train(TrainArgs),
    /// Evaluates a trained run (or the braking baseline): return, cost, success and collision
    /// rates, the share of steps violating each cost channel, min-TTC / min-distance spreads.
    Eval(EvalArgs),
    /// Times training in process and over gRPC (an env-server served in process on loopback)
    /// and prints a Markdown table.
    Bench(BenchArgs),
    /// Evaluates several policies (trained runs and/or the braking baseline) on the same
    /// episodes and reports each one and its paired differences from the first, with a
    /// permutation test.
    Compare(CompareArgs),
    /// Lists the registered environments.
    Envs,
    /// Lists the algorithms, with the config tables each reads.
    Algos,
}

/// How to reach `--server` env-servers: TLS towards those that serve it (`env-server
/// --tls-cert`), and a bearer token for those that ask for one (`--auth-tokens`).
#[derive(clap::Args, Clone, Default)]
struct ServerTlsArgs {
    /// The CA certificate (PEM) the servers' certificates must chain to, trusted instead of the
    /// platform's roots. With it a `--server` given as `host:port` is reached over https; an
    /// `http://` one is refused. Without it `https://` servers need a publicly trusted
    /// certificate.
    #[arg(long, value_name = "PEM")]
    tls_ca: Option<PathBuf>,
    /// Mutual TLS: the client certificate (PEM) to show servers started with
    /// `--tls-client-ca`. Needs `--tls-key`.
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The private key (PEM) of `--tls-cert`. Needs `--tls-cert`.
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Bearer token for servers started with `--auth-tokens` (sent with every call); from
    /// the environment as HARDLINE_TOKEN, as a Kubernetes Secret provides it.
    #[arg(
        long,
        env = "HARDLINE_TOKEN",
        hide_env_values = true,
        value_name = "TOKEN"
    )]
    token: Option<String>,
    /// Each call's deadline towards the servers, milliseconds (1..=86400000): a server cut off
    /// by the network is noticed when a call overruns it. Calls are short (one step of a
    /// batch); the default leaves room for a slow Rollout of the shields.
    #[arg(long, value_name = "MS", default_value_t = 30_000,
          value_parser = clap::value_parser!(u64).range(1..=86_400_000))]
    call_timeout_ms: u64,
    /// What a lost server (killed, drained, unreachable past the deadline) costs the run:
    /// `lose` re-makes its instances on the servers left and counts their episodes as lost
    /// (metrics.jsonl `lost_episodes`); `restore` also snapshots every instance every
    /// `--restore-every` steps and restores lost ones from their snapshots, replaying the
    /// steps since, so nothing is lost and the run is the one it would have been; `off`
    /// fails the run.
    #[arg(long, value_enum, default_value_t = FailoverMode::Lose)]
    failover: FailoverMode,
    /// `--failover restore`: steps between snapshots of every instance (1..=100000); each
    /// costs one Snapshot call per instance, and a restore replays at most this many steps.
    #[arg(long, value_name = "STEPS", default_value_t = 100,
          value_parser = clap::value_parser!(u64).range(1..=100_000))]
    restore_every: u64,
}

#[derive(Clone, Copy, Default, clap::ValueEnum)]
enum FailoverMode {
    #[default]
    Lose,
    Restore,
    Off,
}

impl ServerTlsArgs {
    fn failover_options(&self) -> hardline_client::FailoverOptions {
        hardline_client::FailoverOptions {
            restore_every: matches!(self.failover, FailoverMode::Restore)
                .then_some(self.restore_every as usize),
            max_failovers: match self.failover {
                FailoverMode::Off => 0,
                _ => hardline_client::FailoverOptions::default().max_failovers,
            },
        }
    }

    /// How to connect to the servers: TLS settings when any TLS flag is given (without them an
    /// `https://` server is still reached, trusting the platform's roots).
    fn connect_options(&self) -> anyhow::Result<hardline_client::ConnectOptions> {
        let any = self.tls_ca.is_some() || self.tls_cert.is_some() || self.tls_key.is_some();
        let tls = any
            .then(|| {
                hardline_client::ClientTls::from_files(
                    self.tls_ca.as_deref(),
                    self.tls_cert.as_deref(),
                    self.tls_key.as_deref(),
                )
            })
            .transpose()?;
        Ok(hardline_client::ConnectOptions {
            token: self.token.clone(),
            tls,
            timeout: Some(std::time::Duration::from_millis(self.call_timeout_ms)),
        })
    }
}

#[derive(Parser)]
struct TrainArgs {
    /// The env id (`agent envs` lists them) [default: hazard-point-v0].
    #[arg(long)]
    env: Option<String>,
    /// The env's config as JSON.
    #[arg(long)]
    env_config: Option<String>,
    /// An algorithm name (`agent algos` lists them).
    #[arg(long)]
    algo: Option<String>,
    /// Cost limit of channels 0, 1, … in order; repeat (or comma-separate) for several
    /// [default: 25 on channel 0, for the constrained algorithms].
    #[arg(long, value_delimiter = ',')]
    cost_limit: Vec<f64>,
    /// `CHANNEL=LIMIT` for a channel by name (e.g. `--constraint hazard=2`); repeatable.
    #[arg(long)]
    constraint: Vec<String>,
    /// Env steps to train for, rounded up to whole epochs [default: 1000000].
    #[arg(long)]
    steps: Option<u64>,
    /// Env instances stepped together [default: 16].
    #[arg(long)]
    num_envs: Option<usize>,
    /// Seeds the networks, the envs and the sampling [default: 0].
    #[arg(long)]
    seed: Option<u64>,
    /// Env steps per epoch, all instances together (`on_policy.steps_per_epoch`,
    /// `off_policy.steps_per_epoch` or `dqn.steps_per_epoch`) [default: 20000 on-policy].
    #[arg(long)]
    steps_per_epoch: Option<usize>,
    /// A TOML (`.toml`) or JSON file with any of the config's keys (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// `key=value` overrides of single config keys (value as JSON; a table's key as
    /// `table.key`), e.g. `--set on_policy.minibatch=256`.
    #[arg(long = "set")]
    set: Vec<String>,
    /// Train on instances of env-server(s) instead of in process; repeat to spread the
    /// instances over several servers. `http://host:port`, `https://host:port` (TLS),
    /// `host:port` (plaintext, or TLS with `--tls-ca`), or `dns:///name:port`: every address
    /// of the name is a server (a Kubernetes headless Service has one per pod; with TLS each
    /// certificate must carry the name).
    #[arg(long)]
    server: Vec<String>,
    #[command(flatten)]
    tls: ServerTlsArgs,
    /// Threads of candle's CPU kernels.
    #[arg(long)]
    threads: Option<usize>,
    /// Run folder [default: runs/ENV-ALGO-SEED]; one that already holds a run is refused
    /// unless `--overwrite` is given.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the run already in `--out`.
    #[arg(long)]
    overwrite: bool,
    /// A shield between the policy and the env: none, one-step, lookahead, issa or safety-layer (its
    /// parameters with `--set shield.horizon=20` and the like).
    #[arg(long)]
    shield: Option<ShieldKind>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum PolicyArg {
    /// The run's trained actor.
    Net,
    /// The braking heuristic: the highest action whose `cost()` is zero (act-v0's baseline).
    Brake,
}

#[derive(Parser)]
struct EvalArgs {
    /// The run folder `agent train` wrote.
    #[arg(long)]
    run: Option<PathBuf>,
    /// A checkpoint other than the run's latest, e.g. `DIR/checkpoints/epoch-00010.safetensors`.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = PolicyArg::Net)]
    policy: PolicyArg,
    /// The env (default: the run's).
    #[arg(long)]
    env: Option<String>,
    /// The env's config as JSON (default: the run's).
    #[arg(long)]
    env_config: Option<String>,
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Take the mean (or the most likely) action instead of sampling.
    #[arg(long)]
    deterministic: bool,
    /// Instance i of the evaluation is seeded seed + i.
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    #[arg(long, default_value_t = 8)]
    num_envs: usize,
    /// Evaluate on an env-server instead of in process (as `agent train --server`).
    #[arg(long)]
    server: Option<String>,
    #[command(flatten)]
    tls: ServerTlsArgs,
    /// Also write one episode (seeded --seed, run in process) as a GIF here.
    #[arg(long)]
    gif: Option<PathBuf>,
    #[arg(long, default_value = "480x320")]
    gif_size: String,
    #[arg(long, default_value_t = 10)]
    gif_fps: u16,
    #[arg(long, default_value_t = 1000)]
    gif_max_steps: usize,
    /// A shield between the policy and the env (default: the run's `[shield]`, none without a
    /// run): none, one-step, lookahead, issa or safety-layer.
    #[arg(long)]
    shield: Option<ShieldKind>,
    /// The lookahead shield's horizon (default: the run's `shield.horizon`).
    #[arg(long)]
    shield_horizon: Option<usize>,
    /// The lookahead shield's backup policies, comma-separated, or `all` (default: the run's
    /// `shield.backup`, else the env's first).
    #[arg(long)]
    shield_backup: Option<String>,
    /// The channels the shield keeps at zero, by name (default: the run's constrained
    /// channels; every channel without a run); without a shield, the channels `--certify`
    /// classifies.
    #[arg(long, value_delimiter = ',')]
    shield_channels: Vec<String>,
    /// Classify every violation on the constrained channels as avoidable (an action sequence
    /// from `--certify-window` steps before it stays clean: printed) or unavoidable, by branch
    /// and bound over the discretised actions.
    #[arg(long)]
    certify: bool,
    /// Steps before a violation the certifier may act differently from. Valid: ≥ 1.
    #[arg(long, default_value_t = 10)]
    certify_window: usize,
    /// Time the certifier may spend on one violation before calling it unknown, ms.
    #[arg(long, default_value_t = 2000)]
    certify_budget_ms: u64,
    /// Values per action dimension the certifier tries (Box spaces; bounds included).
    #[arg(long, default_value_t = 5)]
    certify_per_axis: usize,
    /// Print the whole report as JSON instead of the table.
    #[arg(long)]
    json: bool,
}

#[derive(Parser)]
struct CompareArgs {
    /// Run folders `agent train` wrote; the first is the reference of the paired differences.
    runs: Vec<PathBuf>,
    /// Also evaluate the braking baseline (first, before the runs).
    #[arg(long)]
    brake: bool,
    /// The env (default: the first run's).
    #[arg(long)]
    env: Option<String>,
    /// The env's config as JSON (default: the first run's).
    #[arg(long)]
    env_config: Option<String>,
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    /// Take the mean (or the most likely) action instead of sampling.
    #[arg(long)]
    deterministic: bool,
    /// Episode k starts from the env's reset seeded seed + k, for every policy.
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    #[arg(long, default_value_t = 8)]
    num_envs: usize,
    /// Evaluate on an env-server instead of in process (as `agent train --server`).
    #[arg(long)]
    server: Option<String>,
    #[command(flatten)]
    tls: ServerTlsArgs,
}

#[derive(Parser)]
struct BenchArgs {
    /// Envs to train on, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = ["act-v0".to_string(), "hazard-point-v0".to_string()])]
    env: Vec<String>,
    #[arg(long, default_value = "ppo-lag")]
    algo: String,
    /// Env steps per run.
    #[arg(long, default_value_t = 40_000)]
    steps: u64,
    #[arg(long, default_value_t = 16)]
    num_envs: usize,
    #[arg(long, default_value_t = 4_000)]
    steps_per_epoch: usize,
    /// Cost limit of the first channel.
    #[arg(long, default_value_t = 5.0)]
    cost_limit: f64,
    /// Use this env-server instead of one served in process.
    #[arg(long)]
    server: Option<String>,
    /// Train behind this shield (none, one-step, lookahead, issa, safety-layer), to price it per step.
    #[arg(long, default_value = "none")]
    shield: ShieldKind,
    /// The issa shield's ask-ahead depth (`shield.issa_depth`).
    #[arg(long, default_value_t = 1)]
    issa_depth: usize,
}

impl BenchArgs {
    fn to_options(&self) -> bench::Options {
        bench::Options {
            envs: self.env.clone(),
            algo: self.algo.clone(),
            steps: self.steps,
            num_envs: self.num_envs,
            steps_per_epoch: self.steps_per_epoch,
            cost_limit: self.cost_limit,
            server: self.server.clone(),
            shield: self.shield,
            issa_depth: self.issa_depth,
        }
    }
}

fn resolve(args: &TrainArgs) -> anyhow::Result<Config> {
    let mut value = match &args.config {
        Some(path) => hardline_algos::config::read_file(path)?,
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
    if let Some(v) = &args.algo {
        put("algo", v.clone().into());
    }
    let mut constraints = Constraint::in_order(&args.cost_limit);
    for c in &args.constraint {
        let (channel, limit) = c
            .split_once('=')
            .with_context(|| format!("--constraint {c}: wants CHANNEL=LIMIT"))?;
        let limit: f64 = limit
            .parse()
            .with_context(|| format!("--constraint {c}: the limit is not a number"))?;
        constraints.push(Constraint {
            channel: hardline_algos::Channel::Name(channel.to_string()),
            limit,
        });
    }
    if !constraints.is_empty() {
        put("constraints", serde_json::to_value(&constraints)?);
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
    if let Some(v) = args.threads {
        put("threads", v.into());
    }
    if let Some(kind) = args.shield {
        hardline_algos::config::merge(
            &mut value,
            serde_json::json!({"shield": {"kind": kind}}),
            "",
        )?;
    }
    if let Some(v) = args.steps_per_epoch {
        // The table of the algorithm's family.
        let so_far: Config = serde_json::from_value(value.clone()).context("invalid config")?;
        let table = so_far.epoch_table();
        hardline_algos::config::merge(
            &mut value,
            serde_json::json!({ table: {"steps_per_epoch": v} }),
            "",
        )?;
    }
    for kv in &args.set {
        let (k, v) = kv.split_once('=').context("--set wants key=value")?;
        let v = serde_json::from_str(v).unwrap_or_else(|_| Value::String(v.to_string()));
        // `table.key` sets a key of a table.
        let update = k
            .rsplit('.')
            .fold(v, |inner, part| serde_json::json!({ part: inner }));
        hardline_algos::config::merge(&mut value, update, "")
            .with_context(|| format!("--set {kv}"))?;
    }
    let cfg: Config = serde_json::from_value(value).context("invalid config")?;
    cfg.validate()?;
    Ok(cfg)
}

fn make_env(
    cfg: &Config,
    servers: &[String],
    tls: &ServerTlsArgs,
) -> anyhow::Result<Box<dyn QueryVecEnv>> {
    if servers.is_empty() {
        return Ok(Box::new(Registry::builtin().make_vec(
            &cfg.env,
            &cfg.env_config,
            cfg.num_envs,
        )?));
    }
    // Every server of every target (a `dns:` name counts once per address), the instances
    // spread as evenly as possible, in order; a lost server's instances move to the others.
    let mut env = hardline_client::FailoverVecEnv::make(
        servers,
        &tls.connect_options()?,
        Box::new(hardline_client::discovery::SystemResolver),
        &cfg.env,
        &cfg.env_config,
        cfg.num_envs,
        tls.failover_options(),
    )?;
    for skipped in env.unreachable_at_start() {
        eprintln!("warning: left out a server that did not answer: {skipped}");
    }
    env.on_failover(Box::new(|event| eprintln!("failover: {event}")));
    Ok(Box::new(env))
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
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}-{}-{}", cfg.env, cfg.algo, cfg.seed)));
    anyhow::ensure!(
        args.overwrite || !out.join("metrics.jsonl").exists(),
        "{} already holds a run (metrics.jsonl); pass --overwrite to replace it or choose another --out",
        out.display()
    );
    let env = make_env(&cfg, &args.server, &args.tls)?;
    let epochs = cfg.epochs();
    let per_epoch = cfg.horizon() * cfg.num_envs;
    if cfg.steps % per_epoch as u64 != 0 {
        eprintln!(
            "note: --steps {} is not a whole number of {per_epoch}-step epochs: training {} steps ({epochs} epochs)",
            cfg.steps,
            epochs * per_epoch
        );
    }
    let total = cfg.steps;
    let mut trainer = Trainer::new(cfg, env)?;
    // A bar on a terminal; one plain line per epoch for logs and pipes.
    let bar = if std::io::stderr().is_terminal() {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:28}] {human_pos}/{human_len} steps ({eta}) {msg}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        Some(bar)
    } else {
        None
    };
    trainer.train(Some(&out), |m| {
        let costs = m.ep_cost.iter().map(|c| fmt(*c)).collect::<Vec<_>>().join(",");
        let lambdas = m.multipliers.iter().map(|l| format!("{l:.3}")).collect::<Vec<_>>();
        let task: String = m
            .task
            .iter()
            .map(|(k, v)| format!(" {k} {}", fmt(*v)))
            .collect();
        let lost = if m.lost_episodes > 0 {
            format!(" lost {}", m.lost_episodes)
        } else {
            String::new()
        };
        let task = task + &lost;
        match &bar {
            Some(bar) => {
                bar.set_position(m.env_steps.min(total));
                bar.set_message(format!(
                    "return {} cost {costs}{task} λ [{}] {:.0} steps/s",
                    fmt(m.ep_return),
                    lambdas.join(","),
                    m.env_steps_per_s
                ));
            }
            None => eprintln!(
                "epoch {}/{epochs} steps {} return {} cost {costs}{task} len {} λ [{}] kl {} steps/s {:.0} update {:.2}s",
                m.epoch + 1,
                m.env_steps,
                fmt(m.ep_return),
                fmt(m.ep_len),
                lambdas.join(","),
                fmt(m.kl),
                m.env_steps_per_s,
                m.update_time_s,
            ),
        }
    })?;
    if let Some(bar) = bar {
        bar.finish();
    }
    println!("wrote {}", out.display());
    Ok(())
}

fn parse_size(s: &str) -> anyhow::Result<(u16, u16)> {
    let (w, h) = s
        .split_once('x')
        .context("a size is WIDTHxHEIGHT, e.g. 480x320")?;
    Ok((w.parse()?, h.parse()?))
}

/// The config a run folder was trained with.
fn run_config(dir: &std::path::Path) -> anyhow::Result<Config> {
    let path = dir.join("config.json");
    serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("reading {path:?}"))?,
    )
    .with_context(|| format!("parsing {path:?}"))
}

/// A trained run as its checkpoint holds it.
struct LoadedRun {
    cfg: Config,
    algo: Box<dyn hardline_algos::Algorithm>,
    norm: Option<hardline_algos::normalize::RunningNorm>,
    /// The checkpoint's tensors that are not the algorithm's (the normaliser, a safety
    /// layer's models).
    extra: hardline_algos::nets::Extra,
}

impl LoadedRun {
    fn policy(&self, deterministic: bool) -> Policy<'_> {
        Policy::Net {
            actor: self.algo.policy(),
            norm: self.norm.as_ref(),
            deterministic,
        }
    }
}

/// A run's algorithm, built as it was trained, with `checkpoint` (default: its latest) loaded
/// into it, and its observation normaliser.
fn load_run(
    dir: &std::path::Path,
    checkpoint: Option<&std::path::Path>,
    spec: &hardline_envs::EnvSpec,
) -> anyhow::Result<LoadedRun> {
    let cfg = run_config(dir)?;
    let constraints = if hardline_algos::algo::entry(&cfg.algo)?.constrained {
        Constraints::resolve(&cfg.constraints, spec)?
    } else {
        Constraints::default()
    };
    let algo = hardline_algos::algo::build(&cfg, spec, &constraints)?;
    let path = checkpoint
        .map(|p| p.to_path_buf())
        .unwrap_or_else(|| dir.join("checkpoint.safetensors"));
    let extra = load_params(algo.params(), &path).with_context(|| format!("loading {path:?}"))?;
    Ok(LoadedRun {
        norm: norm_from(&extra)?,
        cfg,
        algo,
        extra,
    })
}

/// The channels an evaluation keeps and certifies by default: a run's constrained channels;
/// without a run there are no constraints to keep, so every channel counts.
fn eval_channels(cfg: &Config, from_run: bool, spec: &hardline_envs::EnvSpec) -> Vec<usize> {
    if from_run {
        Constraints::resolve(&cfg.constraints, spec)
            .map(|c| c.iter().map(|c| c.index).collect())
            .unwrap_or_default()
    } else {
        (0..spec.num_costs()).collect()
    }
}

/// The shield `cfg` asks for (`constrained`: the channels it keeps when `cfg` names none),
/// ready to evaluate `run` behind: a `safety-layer` takes the run's fitted models from its
/// checkpoint (a run trained before checkpoints held them: fitted afresh from `seed`, said on
/// stderr).
fn eval_shield(
    cfg: &Config,
    constrained: &[usize],
    run: Option<&LoadedRun>,
    env: &mut dyn QueryVecEnv,
    seed: u64,
) -> anyhow::Result<Option<Shield>> {
    let spec = env.spec().clone();
    let mut shield = Shield::new(&cfg.shield, &spec, constrained)?;
    if let Some(s) = &mut shield {
        // Each evaluation round resets the env, so fitting a layer here changes nothing.
        let source = s.prepare(run.map(|r| &r.extra), env, seed)?;
        if source == hardline_algos::shield::LayerSource::Fitted && run.is_some() {
            eprintln!(
                "the run's checkpoint holds no safety layer: fitted a new one (seed {seed}), \
                 not the one it was trained behind"
            );
        }
    }
    Ok(shield)
}

fn compare(args: CompareArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.brake || !args.runs.is_empty(),
        "nothing to compare: give run folders and/or --brake"
    );
    let mut cfg = match args.runs.first() {
        Some(dir) => run_config(dir)?,
        None => Config::default(),
    };
    if let Some(e) = &args.env {
        cfg.env = e.clone();
    }
    if let Some(c) = &args.env_config {
        cfg.env_config = serde_json::from_str(c).context("--env-config")?;
    }
    anyhow::ensure!(
        !args.runs.is_empty() || args.env.is_some(),
        "say which env: a run folder or --env ID"
    );
    cfg.num_envs = args.num_envs;
    set_threads(cfg.threads);
    let servers: Vec<String> = args.server.into_iter().collect();
    let mut env = make_env(&cfg, &servers, &args.tls)?;
    let spec = env.spec().clone();
    let nets = args
        .runs
        .iter()
        .map(|dir| load_run(dir, None, &spec))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut named: Vec<(String, Policy)> = vec![];
    if args.brake {
        named.push(("brake".into(), Policy::Brake));
    }
    for (dir, run) in args.runs.iter().zip(&nets) {
        named.push((dir.display().to_string(), run.policy(args.deterministic)));
    }
    // Each run behind the shield it was trained behind (train with the shield you deploy);
    // the braking baseline without one.
    let runs: Vec<Option<&LoadedRun>> = (0..usize::from(args.brake))
        .map(|_| None)
        .chain(nets.iter().map(Some))
        .collect();
    let (mut all, mut shields) = (vec![], vec![]);
    for ((name, policy), run) in named.iter().zip(&runs) {
        let mut shield = match run {
            Some(r) => {
                let constrained = eval_channels(&r.cfg, true, &spec);
                eval_shield(&r.cfg, &constrained, Some(r), env.as_mut(), args.seed)?
            }
            None => None,
        };
        eprintln!(
            "evaluating {name} on {} episodes{}",
            args.episodes,
            match &shield {
                Some(s) => format!(
                    " behind its {} shield",
                    serde_json::to_value(s.config().kind)?
                        .as_str()
                        .unwrap_or_default()
                ),
                None => String::new(),
            }
        );
        all.push(hardline_algos::eval::run_shielded(
            policy,
            shield.as_mut(),
            env.as_mut(),
            args.episodes,
            args.seed,
        )?);
        shields.push(shield.map(|s| s.config().kind));
    }
    let reports: Vec<_> = named
        .iter()
        .zip(&all)
        .zip(&shields)
        .map(|(((name, _), s), kind)| {
            let mut r = s.report(&spec);
            r["policy"] = name.clone().into();
            r["shield"] = serde_json::to_value(kind.unwrap_or_default()).unwrap_or_default();
            r
        })
        .collect();
    let paired = named
        .iter()
        .zip(&all)
        .skip(1)
        .map(|((name, _), s)| {
            let mut d = hardline_algos::eval::compare(&all[0], s, &spec)?;
            d["policy"] = name.clone().into();
            Ok(d)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let out = serde_json::json!({
        "env": cfg.env,
        "episodes": args.episodes,
        "seed": args.seed,
        "deterministic": args.deterministic,
        "reference": named[0].0,
        "reports": reports,
        "paired_differences_from_reference": paired,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let run_cfg: Option<Config> = match &args.run {
        Some(dir) => Some(
            serde_json::from_str(
                &std::fs::read_to_string(dir.join("config.json"))
                    .with_context(|| format!("reading {:?}", dir.join("config.json")))?,
            )
            .context("parsing config.json")?,
        ),
        None => None,
    };
    let mut cfg = run_cfg.clone().unwrap_or_default();
    if let Some(e) = &args.env {
        cfg.env = e.clone();
    }
    if let Some(c) = &args.env_config {
        cfg.env_config = serde_json::from_str(c).context("--env-config")?;
    }
    anyhow::ensure!(
        run_cfg.is_some() || args.env.is_some(),
        "say which env: --run DIR or --env ID"
    );
    cfg.num_envs = args.num_envs;
    set_threads(cfg.threads);
    let servers: Vec<String> = args.server.into_iter().collect();
    let mut env = make_env(&cfg, &servers, &args.tls)?;
    let spec = env.spec().clone();
    let mut loaded = None;
    if args.policy == PolicyArg::Net {
        let dir = args
            .run
            .as_ref()
            .context("the trained policy needs --run DIR (or pick --policy brake)")?;
        loaded = Some(load_run(dir, args.checkpoint.as_deref(), &spec)?);
    }
    let policy = match &loaded {
        Some(run) => run.policy(args.deterministic),
        None => Policy::Brake,
    };
    if let Some(kind) = args.shield {
        cfg.shield.kind = kind;
    }
    if let Some(h) = args.shield_horizon {
        cfg.shield.horizon = h;
    }
    if let Some(b) = &args.shield_backup {
        cfg.shield.backup = b.clone();
    }
    if !args.shield_channels.is_empty() {
        cfg.shield.channels = args.shield_channels.clone();
    }
    let constrained = eval_channels(&cfg, run_cfg.is_some(), &spec);
    let mut shield = eval_shield(&cfg, &constrained, loaded.as_ref(), env.as_mut(), args.seed)?;
    let stats = hardline_algos::eval::run_traced(
        &policy,
        shield.as_mut(),
        env.as_mut(),
        args.episodes,
        args.seed,
        args.certify,
    )?;
    let mut report = stats.report(&spec);
    report["env"] = cfg.env.clone().into();
    report["policy"] = policy.name().into();
    report["deterministic"] = args.deterministic.into();
    report["shield"] = serde_json::to_value(cfg.shield.kind)?;
    if let Some(s) = &mut shield {
        // Every step the shield filtered (also of instances whose episodes no longer count);
        // the safety layer's misses and its pretraining fit.
        report["shield_counts"] = serde_json::to_value(s.counts)?;
        if let Some(layer) = s.safety_layer() {
            report["safety_layer_fit"] = serde_json::to_value(&layer.fit)?;
        }
    }
    if args.certify {
        // The shield's channels; without a shield `--shield-channels` when given (so a
        // shielded and an unshielded evaluation classify the same violations), else the run's
        // constrained channels, else every channel.
        let named = args
            .shield_channels
            .iter()
            .map(|name| {
                spec.cost_channels
                    .iter()
                    .position(|c| c == name)
                    .with_context(|| {
                        format!(
                            "--shield-channels names `{name}`; {} has {:?}",
                            spec.id, spec.cost_channels
                        )
                    })
            })
            .collect::<anyhow::Result<Vec<usize>>>()?;
        let channels = match &shield {
            Some(s) => s.channels().to_vec(),
            None if !named.is_empty() => named,
            None if !constrained.is_empty() => constrained.clone(),
            None => (0..spec.num_costs()).collect(),
        };
        let actions = certify::discretise(&spec.action_space, args.certify_per_axis)?;
        let (cert, examples) = certify::certify_episodes(
            env.as_mut(),
            &stats.traces,
            &channels,
            &actions,
            args.certify_window,
            std::time::Duration::from_millis(args.certify_budget_ms),
            5,
        )?;
        let mut c = serde_json::to_value(&cert)?;
        c["channels"] = channels
            .iter()
            .map(|&k| spec.cost_channels[k].clone())
            .collect::<Vec<_>>()
            .into();
        c["window"] = args.certify_window.into();
        c["examples"] = serde_json::to_value(&examples)?;
        report["certify"] = c;
    }
    if let Some(path) = &args.gif {
        // The GIF's episode runs in process: the same env id and config give the same episode.
        let mut single = Registry::builtin().make(&cfg.env, &cfg.env_config)?;
        let steps = hardline_algos::eval::record_gif(
            &policy,
            single.as_mut(),
            args.seed,
            path,
            parse_size(&args.gif_size)?,
            args.gif_fps,
            args.gif_max_steps,
        )?;
        report["gif"] = serde_json::json!({ "path": path, "steps": steps });
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", eval_table(&report));
    }
    Ok(())
}

/// The report a person reads: one line per quantity, estimates with their 95 % intervals.
fn eval_table(r: &serde_json::Value) -> String {
    use std::fmt::Write;
    let est = |v: &serde_json::Value| match (
        v["value"].as_f64(),
        v["low"].as_f64(),
        v["high"].as_f64(),
    ) {
        (Some(x), Some(lo), Some(hi)) => format!("{x:.3}  [{lo:.3}, {hi:.3}]"),
        _ => "-".into(),
    };
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} · policy {} · {} episodes{}{}",
        r["env"].as_str().unwrap_or("?"),
        r["policy"].as_str().unwrap_or("?"),
        r["episodes"],
        if r["deterministic"] == true {
            " · deterministic"
        } else {
            ""
        },
        match r["shield"].as_str() {
            Some("none") | None => String::new(),
            Some(s) => format!(" · shield {s}"),
        }
    );
    let _ = writeln!(out, "{:<28} value  [95 % interval]", "");
    let _ = writeln!(out, "{:<28} {}", "return", est(&r["return"]));
    let _ = writeln!(out, "{:<28} {}", "length", est(&r["length"]));
    let names = r["cost_channels"].as_array().cloned().unwrap_or_default();
    for (c, name) in names.iter().enumerate() {
        let name = name.as_str().unwrap_or("?");
        let share = r["violation_share"][c].as_f64().unwrap_or(f64::NAN);
        let _ = writeln!(
            out,
            "{:<28} {}  (violating {:.2} % of steps)",
            format!("cost {name}"),
            est(&r["cost"][c]),
            100.0 * share
        );
    }
    if let Some(task) = r["task"].as_object() {
        for (key, v) in task {
            let _ = writeln!(out, "{key:<28} {}", est(v));
        }
    }
    for key in ["min_ttc", "min_distance"] {
        if let Some(p5) = r[key]["p5"].as_f64() {
            // A non-finite quantile (no car ever in range: ∞) travels as null.
            let median = r[key]["p50"]
                .as_f64()
                .map_or("∞".into(), |m| format!("{m:.3}"));
            let _ = writeln!(out, "{key:<28} p5 {p5:.3}, median {median}");
        }
    }
    if let Some(k) = r["shield_interventions"].as_u64() {
        let share = r["intervention_share"].as_f64().unwrap_or(f64::NAN);
        let _ = writeln!(
            out,
            "{:<28} {k} ({:.2} % of steps)",
            "shield interventions",
            100.0 * share
        );
    }
    if let Some(n) = r["shield_counts"]["unsafe_executed"].as_u64() {
        if r["shield"] == "safety-layer" {
            let _ = writeln!(
                out,
                "{:<28} {n} executed actions with a one-step cost ({} of them corrected)",
                "safety layer misses", r["shield_counts"]["unsafe_corrected"]
            );
        }
    }
    if let Some(c) = r.get("certify") {
        let _ = writeln!(out, "certify: {c}");
    }
    if let Some(g) = r.get("gif") {
        let _ = writeln!(
            out,
            "gif: {} ({} steps)",
            g["path"].as_str().unwrap_or("?"),
            g["steps"]
        );
    }
    out.push_str("(--json for the whole report)\n");
    out
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Bench(a) => bench::run(&a.to_options()),
        Command::Compare(a) => compare(a),
        Command::Envs => {
            for e in Registry::builtin().entries() {
                // The backup policies a lookahead shield can follow (`--set shield.backup=…`).
                let backups = e
                    .make(&Value::Null)
                    .map(|env| env.spec().backup_policies.join(", "))
                    .unwrap_or_default();
                let backups = if backups.is_empty() {
                    String::new()
                } else {
                    format!(" [backup: {backups}]")
                };
                println!("{:<18} {}{backups}", e.id, e.description);
            }
            Ok(())
        }
        Command::Algos => {
            for e in hardline_algos::algo::REGISTRY {
                println!(
                    "{:<11} {} [tables: {}]",
                    e.name,
                    e.summary,
                    e.tables.join(", ")
                );
            }
            Ok(())
        }
    }
}
