//! Training that outlives its servers: [`FailoverVecEnv`] spreads instances over every server
//! of its targets, as [`RemoteVecEnv::make_spread`] does, and when a server is lost mid-run —
//! killed (the connection is reset or refused), drained (SIGTERM: GOAWAY, then Make answers
//! UNAVAILABLE) or cut off by the network (a call overruns [`ConnectOptions::timeout`]) — it
//! re-creates that server's instances on the servers that remain and goes on.
//!
//! What happens to the lost instances' episodes is the [`FailoverOptions::restore_every`]
//! choice:
//!
//! * **lost** (`None`, the default): the replacements start new episodes and the step reports
//!   each lost row with [`Batch::lost`] (see there for the row's shape). Learners count those
//!   episodes as lost — not finished — and keep no transition for the step that never ran.
//! * **restore** (`Some(k)`): every `k` steps the env snapshots every instance and then keeps
//!   the actions it steps; a lost instance is restored from its snapshot on another server and
//!   those actions replayed, so it is exactly where it was (a snapshot holds the whole state,
//!   random stream included) and the step runs as if nothing had happened: the run's
//!   trajectory is the one an uninterrupted run has. The price is one Snapshot call per
//!   instance every `k` steps.
//!
//! The targets are resolved again at every failover (a `dns:` name's addresses are the pods
//! that exist now), and a server once lost is not used again by this env.

use std::collections::HashSet;
use std::ops::Range;
use std::time::{Duration, Instant};

use hardline_envs::{
    instance_seed, Batch, EnvError, EnvSpec, QueryVecEnv, RolloutOutcome, RolloutPlan, VecEnv,
};
use serde_json::Value;

use crate::discovery::{resolve_servers, Resolve, ServerEndpoint};
use crate::{ClientError, ConnectOptions, RemoteVecEnv};

/// What to do with the instances of a lost server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FailoverOptions {
    /// `None`: their episodes are lost and the replacements start new ones. `Some(k)`, k in
    /// 1..=[`FailoverOptions::MAX_RESTORE_EVERY`]: snapshot every instance every `k` steps and
    /// restore a lost one on another server, replaying the steps since its snapshot.
    pub restore_every: Option<usize>,
    /// How many servers the env may lose before a loss fails the call instead (so a run whose
    /// servers keep dying stops with the reason rather than cycling). 0: no failover at all.
    pub max_failovers: usize,
}

impl FailoverOptions {
    /// The longest replay kept: the action log of one checkpoint interval.
    pub const MAX_RESTORE_EVERY: usize = 100_000;
}

impl Default for FailoverOptions {
    fn default() -> Self {
        Self {
            restore_every: None,
            max_failovers: 16,
        }
    }
}

/// One failover, as [`FailoverVecEnv::take_events`] reports it.
#[derive(Debug, Clone)]
pub struct FailoverEvent {
    /// The lost server, as [`ServerEndpoint::describe`] names it.
    pub server: String,
    /// The error that showed it was lost.
    pub error: String,
    /// The instances (global indices) that were on it.
    pub instances: Range<usize>,
    /// The servers that took them, one per part they were split into.
    pub to: Vec<String>,
    /// Whether they were restored (restore mode).
    pub restored: bool,
    /// How many episodes were lost with them: all of them unless restored or lost during a
    /// reset (when none was running).
    pub lost_episodes: usize,
    /// From the failed call's error to the replacements being ready (restored and replayed).
    pub recovery: Duration,
}

impl std::fmt::Display for FailoverEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "server {} lost ({}): instances {}..{} {} on {} in {:.3} s",
            self.server,
            self.error,
            self.instances.start,
            self.instances.end,
            if self.restored {
                "restored from their snapshots and replayed".to_string()
            } else if self.lost_episodes > 0 {
                format!("re-made ({} episodes lost)", self.lost_episodes)
            } else {
                "re-made (during a reset: nothing lost)".to_string()
            },
            self.to.join(", "),
            self.recovery.as_secs_f64()
        )
    }
}

/// Whether `e` says the server is gone (as opposed to refusing this request): a transport
/// failure, this client's own deadline passing (tonic says CANCELLED, "Timeout expired"), a
/// drain, or a handle the server no longer knows (it restarted). A DEADLINE_EXCEEDED the
/// server sends is not a loss: the server is there, and it said the call overran its
/// `--call-timeout-ms`; that error reaches the caller.
pub fn is_server_loss(e: &EnvError) -> bool {
    match e {
        EnvError::Remote { code, message } => match code.as_str() {
            "Unavailable" | "Cancelled" | "Unknown" => true,
            "NotFound" => message.starts_with("no handle"),
            _ => false,
        },
        _ => false,
    }
}

/// How a lost part's instances come back.
#[derive(Clone, Copy)]
enum Recovery {
    /// From the last checkpoint, replayed to where they were.
    Restore,
    /// Reset with these seeds' base (instance `i` of the old part gets `instance_seed(base,
    /// i)`); `lost`: their episodes are reported lost at the next step.
    Reset { base: Option<u64>, lost: bool },
}

/// The error a part of an already lost server fails over with, without a call.
fn lost_earlier() -> EnvError {
    EnvError::Remote {
        code: "Unavailable".into(),
        message: "its server was lost earlier in this run".into(),
    }
}

/// Some instances on one server.
struct Part {
    server: ServerEndpoint,
    env: RemoteVecEnv,
    /// Global index of its first instance.
    start: usize,
    /// What the caller last saw of these rows (the last reset or step's output).
    batch: Batch,
    /// Restore mode: each instance's snapshot at the last checkpoint, and the actions stepped
    /// since (steps × instances × action dim).
    checkpoint: Vec<Vec<u8>>,
    since: Vec<f32>,
    /// Lost mode: made to replace a lost server's instances and not yet reported; `batch`
    /// holds their first observations, `lost_rows` what the caller last saw of the lost ones.
    lost_rows: Option<Batch>,
    /// This step's answer, when the parts stepped at once (see [`FailoverVecEnv::step`]).
    stepped: Option<Result<(), EnvError>>,
}

impl Part {
    fn rows(&self) -> Range<usize> {
        self.start..self.start + self.batch.num_envs
    }
}

/// What [`FailoverVecEnv::on_failover`] calls with each failover.
pub type Listener = Box<dyn FnMut(&FailoverEvent)>;

/// `num_envs` instances over every server of the targets, surviving the loss of servers (see
/// the module docs).
pub struct FailoverVecEnv {
    targets: Vec<String>,
    connect: ConnectOptions,
    resolver: Box<dyn Resolve>,
    env_id: String,
    config: Value,
    spec: EnvSpec,
    num_envs: usize,
    options: FailoverOptions,
    parts: Vec<Part>,
    /// Endpoints lost during this run: not used again.
    lost_servers: HashSet<String>,
    /// The servers that did not answer when the env was made, and why.
    unreachable_at_start: Vec<String>,
    /// The seed of the last reset, for replacements' seeds.
    seed: Option<u64>,
    /// Replacement parts made so far: replacements' seeds never repeat an instance's.
    replacements: u64,
    steps_since_checkpoint: usize,
    events: Vec<FailoverEvent>,
    failovers: usize,
    /// Told of each failover as it happens (the agent logs it).
    listener: Option<Listener>,
}

impl FailoverVecEnv {
    /// Makes `num_envs` instances spread over every server of `targets` (as
    /// [`RemoteVecEnv::make_spread`]); instance `i` is the same instance whatever the servers.
    pub fn make(
        targets: &[String],
        connect: &ConnectOptions,
        resolver: Box<dyn Resolve>,
        env_id: &str,
        config: &Value,
        num_envs: usize,
        options: FailoverOptions,
    ) -> Result<Self, ClientError> {
        if options
            .restore_every
            .is_some_and(|k| !(1..=FailoverOptions::MAX_RESTORE_EVERY).contains(&k))
        {
            return Err(ClientError::new(
                tonic::Code::InvalidArgument,
                format!(
                    "restore_every must be in 1..={}",
                    FailoverOptions::MAX_RESTORE_EVERY
                ),
            ));
        }
        // A server that does not answer now (a pod terminating while the name still lists
        // it) is left out and the instances spread over the others; any other refusal fails.
        let resolved = resolve_servers(targets, resolver.as_ref())?;
        let mut lost_servers = HashSet::new();
        let mut unreachable = vec![];
        let (servers, envs) = loop {
            let live: Vec<ServerEndpoint> = resolved
                .iter()
                .filter(|s| !lost_servers.contains(&s.endpoint))
                .take(num_envs.max(1))
                .cloned()
                .collect();
            if live.is_empty() {
                return Err(ClientError::new(
                    tonic::Code::Unavailable,
                    format!(
                        "no server of {} answered: {}",
                        targets.join(", "),
                        unreachable.join("; ")
                    ),
                ));
            }
            let sizes = crate::discovery::spread(num_envs, live.len())?;
            let mut envs = Vec::with_capacity(live.len());
            let mut failed = None;
            for (server, &n) in live.iter().zip(&sizes) {
                match RemoteVecEnv::make_with(
                    &server.endpoint,
                    &server.options(connect),
                    env_id,
                    config,
                    n,
                ) {
                    Ok(env) => envs.push(env),
                    Err(e) if is_server_loss(&EnvError::from(e.clone())) => {
                        failed = Some((server.clone(), e));
                        break;
                    }
                    Err(e) => {
                        return Err(ClientError::new(
                            e.code,
                            format!(
                                "making {n} × {env_id} on {}: {}",
                                server.describe(),
                                e.message
                            ),
                        ))
                    }
                }
            }
            match failed {
                None => break (live, envs),
                Some((server, e)) => {
                    unreachable.push(format!("{}: {}", server.describe(), e.message));
                    lost_servers.insert(server.endpoint);
                }
            }
        };
        let spec = envs[0].spec().clone();
        let mut start = 0;
        let parts = servers
            .into_iter()
            .zip(envs)
            .map(|(server, env)| {
                let n = env.num_envs();
                let part = Part {
                    server,
                    batch: Batch::new(&spec, n),
                    env,
                    start,
                    checkpoint: vec![],
                    since: vec![],
                    lost_rows: None,
                    stepped: None,
                };
                start += n;
                part
            })
            .collect();
        Ok(Self {
            targets: targets.to_vec(),
            connect: connect.clone(),
            resolver,
            env_id: env_id.to_string(),
            config: config.clone(),
            spec,
            num_envs,
            options,
            parts,
            lost_servers,
            unreachable_at_start: unreachable,
            seed: None,
            replacements: 0,
            steps_since_checkpoint: 0,
            events: vec![],
            failovers: 0,
            listener: None,
        })
    }

    /// Calls `listener` with every failover as it happens (they are also kept for
    /// [`take_events`](Self::take_events)).
    pub fn on_failover(&mut self, listener: Listener) {
        self.listener = Some(listener);
    }

    /// The failovers since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<FailoverEvent> {
        std::mem::take(&mut self.events)
    }

    /// The servers of the targets that did not answer when the env was made (left out, the
    /// instances spread over the others), each with its error.
    pub fn unreachable_at_start(&self) -> &[String] {
        &self.unreachable_at_start
    }

    /// How many servers this env has lost.
    pub fn failovers(&self) -> usize {
        self.failovers
    }

    /// The server of each instance, in order (one entry per part: its endpoint and size).
    pub fn placement(&self) -> Vec<(String, usize)> {
        self.parts
            .iter()
            .map(|p| (p.server.endpoint.clone(), p.batch.num_envs))
            .collect()
    }

    /// Part `p`'s server was lost with `error`: its instances are re-made on the servers that
    /// remain — restored and replayed in restore mode, reset with `fresh_seed` when the loss
    /// came during a reset (nothing to lose), else reset with new seeds and marked lost — and
    /// part `p` is replaced by one part per server that took some.
    fn fail_over(&mut self, p: usize, error: EnvError, during_reset: bool) -> Result<(), EnvError> {
        let began = Instant::now();
        let old = self.parts.remove(p);
        let describe = old.server.describe();
        if self.failovers >= self.options.max_failovers {
            old.env.abandon();
            return Err(EnvError::Remote {
                code: "Unavailable".into(),
                message: format!(
                    "server {describe} lost ({error}) after {} failovers, the most allowed",
                    self.failovers
                ),
            });
        }
        self.failovers += 1;
        self.lost_servers.insert(old.server.endpoint.clone());
        let rows = old.rows();
        let n = rows.len();
        // Restore needs a checkpoint of every instance (a reset takes one).
        let restore =
            self.options.restore_every.is_some() && !during_reset && old.checkpoint.len() == n;
        let recovery = if restore {
            Recovery::Restore
        } else if during_reset {
            // The seeds the lost part would have had; no episode was running.
            Recovery::Reset {
                base: self.seed.map(|s| instance_seed(s, old.start)),
                lost: false,
            }
        } else {
            // Seeds no instance of this run has had: past every original and every earlier
            // replacement.
            self.replacements += 1;
            let past = self.num_envs * self.replacements as usize + old.start;
            Recovery::Reset {
                base: self.seed.map(|s| instance_seed(s, past)),
                lost: true,
            }
        };
        let mut made: Vec<Part> = vec![];
        let mut at = 0;
        let mut failures = vec![];
        while at < n {
            let Some(server) = self.pick_server(n - at, &made)? else {
                old.env.abandon();
                made.into_iter().for_each(|m| m.env.abandon());
                return Err(EnvError::Remote {
                    code: "Unavailable".into(),
                    message: format!(
                        "server {describe} lost ({error}) and no server is left to take its {n} \
                         instances{}",
                        if failures.is_empty() {
                            String::new()
                        } else {
                            format!(" (tried: {})", failures.join("; "))
                        }
                    ),
                });
            };
            let (endpoint, count) = server;
            let local = at..at + count;
            match self.replacement(&endpoint, &old, local.clone(), recovery) {
                Ok(part) => {
                    made.push(part);
                    at += count;
                }
                Err(e) if is_server_loss(&e) => {
                    failures.push(format!("{}: {e}", endpoint.describe()));
                    self.lost_servers.insert(endpoint.endpoint.clone());
                }
                Err(e) => {
                    old.env.abandon();
                    return Err(e);
                }
            }
        }
        let event = FailoverEvent {
            server: describe,
            error: error.to_string(),
            instances: rows,
            to: made.iter().map(|m| m.server.describe()).collect(),
            restored: restore,
            lost_episodes: if restore || during_reset { 0 } else { n },
            recovery: began.elapsed(),
        };
        if let Some(listener) = &mut self.listener {
            listener(&event);
        }
        self.events.push(event);
        old.env.abandon();
        for (k, part) in made.into_iter().enumerate() {
            self.parts.insert(p + k, part);
        }
        Ok(())
    }

    /// A server for (some of) `wanted` instances: the live one of the targets, resolved now,
    /// with the fewest of this env's instances; it takes all of them, or its even share when
    /// several servers remain. `None` when no server is left.
    fn pick_server(
        &self,
        wanted: usize,
        made: &[Part],
    ) -> Result<Option<(ServerEndpoint, usize)>, EnvError> {
        let servers = resolve_servers(&self.targets, self.resolver.as_ref())?;
        let live: Vec<ServerEndpoint> = servers
            .into_iter()
            .filter(|s| !self.lost_servers.contains(&s.endpoint))
            .collect();
        let load = |s: &ServerEndpoint| -> usize {
            self.parts
                .iter()
                .chain(made)
                .filter(|p| p.server.endpoint == s.endpoint)
                .map(|p| p.batch.num_envs)
                .sum()
        };
        let Some(least) = live.iter().min_by_key(|s| load(s)) else {
            return Ok(None);
        };
        Ok(Some((least.clone(), wanted.div_ceil(live.len()))))
    }

    /// Instances `local` (indices within `old`) of a lost part, made on `server`.
    fn replacement(
        &self,
        server: &ServerEndpoint,
        old: &Part,
        local: Range<usize>,
        recovery: Recovery,
    ) -> Result<Part, EnvError> {
        let n = local.len();
        let mut env = RemoteVecEnv::make_with(
            &server.endpoint,
            &server.options(&self.connect),
            &self.env_id,
            &self.config,
            n,
        )?;
        let mut batch = Batch::new(&self.spec, n);
        let a = self.spec.action_dim();
        let mut part_since = vec![];
        let mut checkpoint = vec![];
        let mut lost_rows = None;
        if let Recovery::Restore = recovery {
            checkpoint = old.checkpoint[local.clone()].to_vec();
            // A handle steps only once reset (whatever its instances' states): reset, then
            // overwrite every instance with its snapshot.
            env.reset(None, &mut batch)?;
            let id = env.handle().id.clone();
            for (j, snapshot) in checkpoint.iter().enumerate() {
                env.client()
                    .restore(&id, j, snapshot.clone().into())
                    .map_err(EnvError::from)?;
            }
            // Replay the steps since the checkpoint; the last output is what the caller saw.
            let stride = old.batch.num_envs * a;
            for step in old.since.chunks_exact(stride) {
                let actions = &step[local.start * a..local.end * a];
                env.step(actions, &mut batch)?;
                part_since.extend_from_slice(actions);
            }
            if old.since.is_empty() {
                // Lost right at a checkpoint: the caller's view is the old part's.
                copy_rows(&old.batch, local.clone(), &mut batch, 0);
            }
        } else if let Recovery::Reset { base, lost } = recovery {
            env.reset(base.map(|s| instance_seed(s, local.start)), &mut batch)?;
            if lost {
                let mut seen = Batch::new(&self.spec, n);
                copy_rows(&old.batch, local.clone(), &mut seen, 0);
                lost_rows = Some(seen);
            }
        }
        Ok(Part {
            server: server.clone(),
            env,
            start: old.start + local.start,
            batch,
            checkpoint,
            since: part_since,
            lost_rows,
            stepped: None,
        })
    }

    /// Restore mode: a snapshot of every instance now, and an empty action log.
    fn checkpoint(&mut self) -> Result<(), EnvError> {
        let mut p = 0;
        while p < self.parts.len() {
            if self.on_lost_server(p) {
                self.fail_over(p, lost_earlier(), false)?;
                continue;
            }
            match self.parts[p].env.snapshots() {
                Ok(s) => {
                    self.parts[p].checkpoint = s;
                    self.parts[p].since.clear();
                    p += 1;
                }
                // Restored from the previous checkpoint; then this one is taken again.
                Err(e) if is_server_loss(&e) => self.fail_over(p, e, false)?,
                Err(e) => return Err(e),
            }
        }
        self.steps_since_checkpoint = 0;
        Ok(())
    }

    /// Whether part `p` sits on a server this env has already lost (it fails over without a
    /// call).
    fn on_lost_server(&self, p: usize) -> bool {
        self.lost_servers.contains(&self.parts[p].server.endpoint)
    }

    fn check(&self, out: &Batch) -> Result<(), EnvError> {
        if out.num_envs != self.num_envs || out.obs_dim != self.spec.obs_dim() {
            return Err(EnvError::InvalidArgument(format!(
                "batch was built for {} instances; use Batch::new(spec, {})",
                out.num_envs, self.num_envs
            )));
        }
        Ok(())
    }

    /// Runs `call` on the part of each live server until one answers (snapshot-based queries,
    /// which any instance of the env can answer).
    fn any_part<T>(
        &mut self,
        mut call: impl FnMut(&mut RemoteVecEnv) -> Result<T, EnvError>,
    ) -> Result<T, EnvError> {
        let mut last = None;
        for part in &mut self.parts {
            if self.lost_servers.contains(&part.server.endpoint) {
                continue;
            }
            match call(&mut part.env) {
                Err(e) if is_server_loss(&e) => {
                    self.lost_servers.insert(part.server.endpoint.clone());
                    last = Some(e);
                }
                other => return other,
            }
        }
        Err(last.unwrap_or_else(|| EnvError::Remote {
            code: "Unavailable".into(),
            message: "no server is left".into(),
        }))
    }
}

/// Copies rows `from` of `src` into `dst` starting at row `to`.
fn copy_rows(src: &Batch, from: Range<usize>, dst: &mut Batch, to: usize) {
    let (o, c, k) = (src.obs_dim, src.num_costs, src.num_info);
    let n = from.len();
    let span = |w: usize, r: usize| r * w..(r + n) * w;
    dst.obs[span(o, to)].copy_from_slice(&src.obs[span(o, from.start)]);
    dst.final_obs[span(o, to)].copy_from_slice(&src.final_obs[span(o, from.start)]);
    dst.costs[span(c, to)].copy_from_slice(&src.costs[span(c, from.start)]);
    dst.info[span(k, to)].copy_from_slice(&src.info[span(k, from.start)]);
    dst.final_info[span(k, to)].copy_from_slice(&src.final_info[span(k, from.start)]);
    dst.rewards[to..to + n].copy_from_slice(&src.rewards[from.clone()]);
    dst.terminated[to..to + n].copy_from_slice(&src.terminated[from.clone()]);
    dst.truncated[to..to + n].copy_from_slice(&src.truncated[from.clone()]);
    dst.has_final[to..to + n].copy_from_slice(&src.has_final[from.clone()]);
    dst.lost[to..to + n].copy_from_slice(&src.lost[from]);
}

/// Writes part rows reported lost (see [`Batch::lost`]): the replacement's first observation,
/// the lost step shaped as a truncation at the state the caller last saw.
fn write_lost(fresh: &Batch, seen: &Batch, out: &mut Batch, to: usize) {
    let (o, k, c) = (out.obs_dim, out.num_info, out.num_costs);
    let n = fresh.num_envs;
    let span = |w: usize| to * w..(to + n) * w;
    out.obs[span(o)].copy_from_slice(&fresh.obs);
    out.info[span(k)].copy_from_slice(&fresh.info);
    out.final_obs[span(o)].copy_from_slice(&seen.obs);
    out.final_info[span(k)].copy_from_slice(&seen.info);
    out.costs[span(c)].fill(0.0);
    out.rewards[to..to + n].fill(0.0);
    out.terminated[to..to + n].fill(false);
    out.truncated[to..to + n].fill(true);
    out.has_final[to..to + n].fill(true);
    out.lost[to..to + n].fill(true);
}

impl VecEnv for FailoverVecEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn reset(&mut self, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError> {
        self.check(out)?;
        self.seed = seed;
        let mut p = 0;
        while p < self.parts.len() {
            if self.on_lost_server(p) {
                self.fail_over(p, lost_earlier(), true)?;
                continue;
            }
            let part = &mut self.parts[p];
            part.lost_rows = None;
            let part_seed = seed.map(|s| instance_seed(s, part.start));
            match part.env.reset(part_seed, &mut part.batch) {
                Ok(()) => {
                    copy_rows(&part.batch, 0..part.batch.num_envs, out, part.start);
                    p += 1;
                }
                Err(e) if is_server_loss(&e) => self.fail_over(p, e, true)?,
                Err(e) => return Err(e),
            }
        }
        if self.options.restore_every.is_some() {
            self.checkpoint()?;
        }
        Ok(())
    }

    /// Actions are checked against the spec before any part moves (a refusal changes nothing).
    fn step(&mut self, actions: &[f32], out: &mut Batch) -> Result<(), EnvError> {
        self.check(out)?;
        hardline_envs::check_actions(&self.spec, self.num_envs, actions)?;
        let a = self.spec.action_dim();
        // The parts on live servers step at once, one thread each: a step is a round trip to
        // its server, and the round trips overlap instead of adding up. What they answered is
        // then taken in order, one part at a time, with the failovers.
        for part in &mut self.parts {
            // An error that ended the last step may have left answers behind.
            part.stepped = None;
        }
        let lost_servers = &self.lost_servers;
        let steps_now =
            |p: &Part| p.lost_rows.is_none() && !lost_servers.contains(&p.server.endpoint);
        if self.parts.iter().filter(|p| steps_now(p)).count() > 1 {
            std::thread::scope(|scope| {
                for part in self.parts.iter_mut().filter(|p| steps_now(p)) {
                    scope.spawn(move || {
                        let rows = part.rows();
                        let answer = part
                            .env
                            .step(&actions[rows.start * a..rows.end * a], &mut part.batch);
                        part.stepped = Some(answer);
                    });
                }
            });
        }
        let mut p = 0;
        while p < self.parts.len() {
            if self.parts[p].lost_rows.is_none()
                && self.parts[p].stepped.is_none()
                && self.on_lost_server(p)
            {
                self.fail_over(p, lost_earlier(), false)?;
                continue;
            }
            let part = &mut self.parts[p];
            let rows = part.rows();
            if let Some(seen) = part.lost_rows.take() {
                write_lost(&part.batch, &seen, out, rows.start);
                p += 1;
                continue;
            }
            let part_actions = &actions[rows.start * a..rows.end * a];
            let answer = match part.stepped.take() {
                Some(answer) => answer,
                None => part.env.step(part_actions, &mut part.batch),
            };
            match answer {
                Ok(()) => {
                    if self.options.restore_every.is_some() {
                        part.since.extend_from_slice(part_actions);
                    }
                    copy_rows(&part.batch, 0..rows.len(), out, rows.start);
                    p += 1;
                }
                // The replacements take the same place: stepped next (restore mode), or
                // reported lost.
                Err(e) if is_server_loss(&e) => self.fail_over(p, e, false)?,
                Err(e) => return Err(e),
            }
        }
        if let Some(k) = self.options.restore_every {
            self.steps_since_checkpoint += 1;
            if self.steps_since_checkpoint >= k {
                self.checkpoint()?;
            }
        }
        Ok(())
    }
}

impl QueryVecEnv for FailoverVecEnv {
    fn snapshots(&mut self) -> Result<Vec<Vec<u8>>, EnvError> {
        let mut all = Vec::with_capacity(self.num_envs);
        let mut p = 0;
        while p < self.parts.len() {
            if self.on_lost_server(p) {
                self.fail_over(p, lost_earlier(), false)?;
                continue;
            }
            match self.parts[p].env.snapshots() {
                Ok(s) => {
                    all.extend(s);
                    p += 1;
                }
                Err(e) if is_server_loss(&e) => self.fail_over(p, e, false)?,
                Err(e) => return Err(e),
            }
        }
        Ok(all)
    }

    fn compute_reward(
        &mut self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        self.any_part(|env| env.compute_reward(achieved, desired, out))
    }

    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<(), EnvError> {
        self.any_part(|env| env.cost_at_many(snapshots, actions, costs, infos))
    }

    fn rollout_each(
        &mut self,
        plans: &[RolloutPlan<'_>],
        outs: &mut [RolloutOutcome],
    ) -> Result<(), EnvError> {
        hardline_envs::check_each(self.num_envs, plans.len(), outs.len())?;
        let mut p = 0;
        while p < self.parts.len() {
            if self.on_lost_server(p) {
                self.fail_over(p, lost_earlier(), false)?;
                continue;
            }
            let rows = self.parts[p].rows();
            match self.parts[p]
                .env
                .rollout_each(&plans[rows.clone()], &mut outs[rows])
            {
                Ok(()) => p += 1,
                // Restore mode: the same instances, answered again. Lost mode: the
                // replacements answer (their rows are reported lost at the next step, so the
                // action chosen from this answer is never taken).
                Err(e) if is_server_loss(&e) => self.fail_over(p, e, false)?,
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    fn rollout_at(
        &mut self,
        snapshot: &[u8],
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        self.any_part(|env| env.rollout_at(snapshot, plan, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn remote(code: &str, message: &str) -> EnvError {
        EnvError::Remote {
            code: code.into(),
            message: message.into(),
        }
    }

    #[test]
    fn a_loss_is_a_gone_server_not_a_refusal() {
        for lost in [
            remote("Unavailable", "Connection refused"),
            remote("Cancelled", "Timeout expired"),
            remote("Unknown", "transport error"),
            remote(
                "NotFound",
                "no handle `ab`: never made, closed, reclaimed after idling",
            ),
        ] {
            assert!(is_server_loss(&lost), "{lost}");
        }
        for refused in [
            // The server is there: it says the call overran its own deadline.
            remote("DeadlineExceeded", "the call overran the server's 30000 ms"),
            remote("InvalidArgument", "bad action"),
            remote("NotFound", "unknown env id `x`"),
            remote("ResourceExhausted", "limit"),
            EnvError::InvalidAction("NaN".into()),
        ] {
            assert!(!is_server_loss(&refused), "{refused}");
        }
    }
}
