//! The session registry behind both transports: handles, limits, and one dispatch path for every
//! call. gRPC and HTTP only translate their wire format into `Call`s and back.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hardline_envs::{
    check_plan, Batch, Env, EnvError, EnvSpec, GoalLayout, LocalVecEnv, Registry, RolloutOutcome,
    RolloutPlan, VecEnv, MAX_ROLLOUT_STEPS,
};
use hardline_proto::tensor;
use hardline_proto::v1 as pb;
use pb::session_request::Call;
use pb::session_response::Result as Reply;
use serde_json::Value;

use crate::auth::Caller;
use crate::convert::spec_to_pb;
use crate::error::{clip, ApiError, Code};
use crate::metrics::Metrics;

/// Limits the server enforces; each has a flag in `env-server`.
#[derive(Debug, Clone)]
pub struct Limits {
    pub max_instances: usize,
    pub max_instances_per_handle: usize,
    pub max_message_bytes: usize,
    pub idle_timeout: Duration,
    /// The longest any one call may take; a client's shorter gRPC deadline wins.
    pub call_timeout: Duration,
    /// Most bytes one instance may hold, by its env's [`Env::memory_bound`] (a function of the
    /// config); Make refuses a config over it before building a second instance.
    ///
    /// [`Env::memory_bound`]: hardline_envs::Env::memory_bound
    pub max_instance_bytes: u64,
}

/// Valid values of [`Limits::max_instance_bytes`] (`--max-instance-bytes`): from
/// [`hardline_envs::BASE_INSTANCE_BYTES`] (every instance's floor) to 1 TiB.
pub const INSTANCE_BYTES_RANGE: std::ops::RangeInclusive<u64> =
    hardline_envs::BASE_INSTANCE_BYTES..=1 << 40;

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_instances: 65_536,
            max_instances_per_handle: 4096,
            max_message_bytes: 16 << 20,
            idle_timeout: Duration::from_secs(600),
            call_timeout: Duration::from_secs(30),
            max_instance_bytes: 256 << 20,
        }
    }
}

/// Most candidate actions one Cost call may score.
const MAX_CANDIDATES: usize = 1 << 16;

/// Most goal pairs one ComputeReward call may score.
const MAX_GOALS: usize = 1 << 20;

/// Goal pairs a ComputeReward worker scores between looks at its deadline.
const GOAL_CHUNK: usize = 4096;

/// Env work this short runs on the I/O thread that received the call instead of the blocking
/// pool: handing it to a pool thread and back costs two thread wake-ups (tens of microseconds
/// on a busy or halted vCPU), far more than a microsecond env step. Only Steps qualify — their
/// cost is set by the handle (its env and instance count), not by the request — and only while
/// every recent Step of the handle was this short, so an I/O thread is held for about this long
/// at most (an outlier, e.g. an expensive auto-reset, sends the next Steps back to the pool).
pub(crate) const INLINE_WORK: Duration = Duration::from_micros(50);

/// Default render size, pixels.
const DEFAULT_RENDER_SIDE: u32 = 600;

/// Instances counted against `max_instances`; given back when dropped, which for a handle is
/// when its state is dropped: after it is closed *and* any env work still running on it ends.
struct Reservation {
    live: Arc<AtomicUsize>,
    n: usize,
}

impl Drop for Reservation {
    fn drop(&mut self) {
        self.live.fetch_sub(self.n, Ordering::SeqCst);
    }
}

struct HandleState {
    _reservation: Reservation,
    envs: LocalVecEnv,
    batch: Batch,
    actions: Vec<f32>,
    /// Make's seed, used by the first Reset that gives none.
    pending_seed: Option<u64>,
    /// A spare instance for scoring candidates at snapshots, built on first use.
    probe: Option<Box<dyn Env>>,
}

struct Handle {
    id: String,
    tenant: Option<Arc<str>>,
    env_id: String,
    config: Value,
    num_envs: usize,
    spec: EnvSpec,
    spec_pb: pb::EnvSpec,
    /// Milliseconds since the hub started, at the last call.
    last_used_ms: AtomicU64,
    /// Set when the handle leaves the registry; a call that was waiting for its lock then
    /// answers NOT_FOUND instead of running.
    closed: AtomicBool,
    /// A decaying maximum of the env work one Step of this handle took, nanoseconds
    /// (`u64::MAX` until the first): under [`INLINE_WORK`] the next Step runs inline.
    step_work_ns: AtomicU64,
    state: Arc<tokio::sync::Mutex<HandleState>>,
}

/// One live handle as [`Hub::handles_of`] lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HandleSummary {
    pub id: String,
    pub env_id: String,
    pub num_envs: usize,
    /// Since the handle's last call; past the idle timeout it is reclaimed.
    pub idle: Duration,
}

pub struct Hub {
    registry: Registry,
    listing: pb::ListEnvsResponse,
    handles: Mutex<HashMap<String, Arc<Handle>>>,
    live_instances: Arc<AtomicUsize>,
    limits: Limits,
    /// Calls being dispatched now, by a sequence number: (call, handle).
    in_flight: Mutex<HashMap<u64, (&'static str, String)>>,
    next_call: AtomicU64,
    /// Env work running on the blocking pool now, including work whose call already answered
    /// DEADLINE_EXCEEDED.
    env_work: Arc<AtomicUsize>,
    auth_enabled: bool,
    started: Instant,
    /// Set by [`Hub::drain`] (SIGTERM): Make is refused, every other call still answers.
    draining: AtomicBool,
    pub metrics: Metrics,
}

impl Hub {
    pub fn new(limits: Limits, auth_enabled: bool) -> anyhow::Result<Self> {
        let registry = Registry::builtin();
        let mut envs = Vec::new();
        for entry in registry.entries() {
            let config = entry.default_config();
            let spec = entry.make(&config)?.spec().clone();
            envs.push(pb::EnvInfo {
                env_id: entry.id.to_string(),
                description: entry.description.to_string(),
                default_config_json: config.to_string(),
                spec: Some(spec_to_pb(&spec)),
            });
        }
        Ok(Self {
            registry,
            listing: pb::ListEnvsResponse { envs },
            handles: Mutex::new(HashMap::new()),
            live_instances: Arc::new(AtomicUsize::new(0)),
            limits,
            in_flight: Mutex::new(HashMap::new()),
            next_call: AtomicU64::new(0),
            env_work: Arc::new(AtomicUsize::new(0)),
            auth_enabled,
            started: Instant::now(),
            draining: AtomicBool::new(false),
            metrics: Metrics::default(),
        })
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// From now on Make answers UNAVAILABLE ("draining"), so a client puts its instances on
    /// another server; the handles that exist keep answering until the server exits.
    pub fn drain(&self) {
        self.draining.store(true, Ordering::SeqCst);
    }

    pub fn is_draining(&self) -> bool {
        self.draining.load(Ordering::SeqCst)
    }

    pub fn live_instances(&self) -> usize {
        self.live_instances.load(Ordering::Relaxed)
    }

    pub fn live_handles(&self) -> usize {
        self.handles.lock().expect("handles lock").len()
    }

    fn now_ms(&self) -> u64 {
        self.started.elapsed().as_millis() as u64
    }

    /// Calls being dispatched now, and env work still running on the blocking pool (also after
    /// its call answered DEADLINE_EXCEEDED): what a shutdown cuts short.
    pub fn in_flight(&self) -> (Vec<String>, usize) {
        let calls = self
            .in_flight
            .lock()
            .expect("in-flight lock")
            .values()
            .map(|(name, handle)| {
                if handle.is_empty() {
                    name.to_string()
                } else {
                    format!("{name} on {handle}")
                }
            })
            .collect();
        (calls, self.env_work.load(Ordering::SeqCst))
    }

    /// Runs one call for `caller`: the single path both transports use, with its metrics and log
    /// span. The call's deadline is the server's `call_timeout`, or `client_timeout` (a gRPC
    /// client's `grpc-timeout`) where that is shorter.
    pub async fn dispatch(
        &self,
        caller: &Caller,
        call: Call,
        client_timeout: Option<Duration>,
    ) -> Result<Reply, ApiError> {
        let name = call_name(&call);
        let started = Instant::now();
        let timeout = client_timeout.map_or(self.limits.call_timeout, |t| {
            t.min(self.limits.call_timeout)
        });
        let deadline = started + timeout;
        let handle_id = clip(call_handle(&call).unwrap_or_default(), 40);
        let span = tracing::debug_span!("call", call = name, handle = %handle_id);
        let _enter = span.enter();
        let _in_flight = InFlight::register(self, name, handle_id);
        let result = match call {
            Call::ServerInfo(_) => Ok(Reply::ServerInfo(self.server_info())),
            Call::ListEnvs(_) => Ok(Reply::ListEnvs(self.listing.clone())),
            Call::Make(r) => self.make(caller, r, deadline).await.map(Reply::Make),
            Call::Reset(r) => self.reset(caller, r, deadline).await.map(Reply::Reset),
            Call::Step(r) => self.step(caller, r, deadline).await.map(Reply::Step),
            Call::Cost(r) => self.cost(caller, r, deadline).await.map(Reply::Cost),
            Call::Rollout(r) => self.rollout(caller, r, deadline).await.map(Reply::Rollout),
            Call::ComputeReward(r) => self
                .compute_reward(caller, r, deadline)
                .await
                .map(Reply::ComputeReward),
            Call::Snapshot(r) => self
                .snapshot(caller, r, deadline)
                .await
                .map(Reply::Snapshot),
            Call::Restore(r) => self.restore(caller, r, deadline).await.map(Reply::Restore),
            Call::Render(r) => self.render(caller, r, deadline).await.map(Reply::Render),
            Call::Close(r) => self.close(caller, r).map(Reply::Close),
        };
        // Every reply fits the message limit, or the call is refused here with
        // RESOURCE_EXHAUSTED rather than by the encoder as OUT_OF_RANGE. Only replies whose call
        // changed nothing (Snapshot, Render) can get here over the limit: Make refuses a handle
        // whose Step or Reset reply could exceed it, and Cost checks before it scores.
        let result = result.and_then(|reply| {
            let bytes = reply.encoded_len() + SESSION_OVERHEAD;
            if bytes > self.limits.max_message_bytes {
                Err(ApiError::over_limit(format!(
                    "the reply would be {bytes} bytes, over the message limit of {}",
                    self.limits.max_message_bytes
                )))
            } else {
                Ok(reply)
            }
        });
        let elapsed = started.elapsed();
        let code = result.as_ref().err().map(|e| e.code.name()).unwrap_or("OK");
        self.metrics.observe_call(name, code, elapsed);
        match &result {
            Ok(_) => tracing::debug!(micros = elapsed.as_micros() as u64, "ok"),
            Err(e) if e.code == Code::Internal => tracing::error!(error = %e, "failed"),
            Err(e) => tracing::debug!(error = %e, "refused"),
        }
        result
    }

    fn server_info(&self) -> pb::ServerInfoResponse {
        let mut capabilities: Vec<String> = [
            "session",
            "cost_at_snapshots",
            "rollout",
            "compute_reward",
            "render_png",
            "grpc_health",
            "grpc_reflection",
        ]
        .map(String::from)
        .into();
        if self.auth_enabled {
            capabilities.push("auth".into());
        }
        pb::ServerInfoResponse {
            protocol_version: hardline_proto::PROTOCOL_VERSION.into(),
            server_version: env!("CARGO_PKG_VERSION").into(),
            capabilities,
            limits: Some(pb::Limits {
                max_instances: self.limits.max_instances as u32,
                max_instances_per_handle: self.limits.max_instances_per_handle as u32,
                max_message_bytes: self.limits.max_message_bytes as u64,
                idle_timeout_ms: self.limits.idle_timeout.as_millis() as u64,
                call_timeout_ms: self.limits.call_timeout.as_millis() as u64,
                max_instance_bytes: self.limits.max_instance_bytes,
            }),
        }
    }

    /// The handle, if it exists and belongs to the caller; marks it used.
    fn handle(&self, caller: &Caller, id: &str) -> Result<Arc<Handle>, ApiError> {
        if !is_handle_id(id) {
            return Err(ApiError::new(
                Code::NotFound,
                format!(
                    "no handle `{}`: handles are 32 lowercase hex digits, as Make answers",
                    clip(id, 40)
                ),
            ));
        }
        let handle = self
            .handles
            .lock()
            .expect("handles lock")
            .get(id)
            .cloned()
            .ok_or_else(|| {
                ApiError::new(
                    Code::NotFound,
                    format!("no handle `{id}`: never made, closed, reclaimed after idling, or closed after a call on it overran its deadline"),
                )
            })?;
        if handle.tenant != caller.tenant {
            return Err(ApiError::new(
                Code::PermissionDenied,
                format!("handle `{id}` belongs to another tenant"),
            ));
        }
        handle.last_used_ms.store(self.now_ms(), Ordering::Relaxed);
        Ok(handle)
    }

    /// The spec of a handle the caller owns (for transports that label outputs).
    pub fn spec_of(&self, caller: &Caller, id: &str) -> Result<(pb::EnvSpec, usize), ApiError> {
        let h = self.handle(caller, id)?;
        Ok((h.spec_pb.clone(), h.num_envs))
    }

    /// The caller's tenant's handles (every handle when auth is off), sorted by id. Listing
    /// does not count as use: a viewer polling this list must not keep idle handles alive.
    pub fn handles_of(&self, caller: &Caller) -> Vec<HandleSummary> {
        let now = self.now_ms();
        let mut mine: Vec<HandleSummary> = self
            .handles
            .lock()
            .expect("handles lock")
            .values()
            .filter(|h| h.tenant == caller.tenant)
            .map(|h| HandleSummary {
                id: h.id.clone(),
                env_id: h.env_id.clone(),
                num_envs: h.num_envs,
                idle: Duration::from_millis(
                    now.saturating_sub(h.last_used_ms.load(Ordering::Relaxed)),
                ),
            })
            .collect();
        mine.sort_by(|a, b| a.id.cmp(&b.id));
        mine
    }

    /// Counts `n` more live instances, or refuses if that would pass `max_instances`. The
    /// reservation comes first so concurrent Makes cannot overshoot the limit together.
    fn reserve(&self, n: usize) -> Result<Reservation, ApiError> {
        let before = self.live_instances.fetch_add(n, Ordering::SeqCst);
        let reservation = Reservation {
            live: self.live_instances.clone(),
            n,
        };
        if before + n > self.limits.max_instances {
            return Err(ApiError::new(
                Code::ResourceExhausted,
                format!(
                    "{n} more instances would exceed the server's limit of {} ({before} live); close handles first",
                    self.limits.max_instances
                ),
            ));
        }
        Ok(reservation)
    }

    async fn make(
        &self,
        caller: &Caller,
        r: pb::MakeRequest,
        deadline: Instant,
    ) -> Result<pb::MakeResponse, ApiError> {
        if self.is_draining() {
            return Err(ApiError::new(
                Code::Unavailable,
                "this server is draining (shutting down) and takes no new handle; make it on \
                 another server",
            ));
        }
        let num_envs = (r.num_envs as usize).max(1);
        // The env id quoted at most 40 characters long (the registered ids in full).
        let entry = *self.registry.get(&r.env_id).map_err(|e| match e {
            EnvError::UnknownEnv { known, .. } => ApiError::new(
                Code::NotFound,
                format!(
                    "unknown env id `{}`; registered ids: {known}",
                    clip(&r.env_id, 40)
                ),
            ),
            e => ApiError::from(e),
        })?;
        if num_envs > self.limits.max_instances_per_handle {
            return Err(ApiError::over_limit(format!(
                "num_envs {num_envs} exceeds the per-handle limit of {}",
                self.limits.max_instances_per_handle
            )));
        }
        let reservation = self.reserve(num_envs)?;
        let limit = self.limits.max_message_bytes;
        let instance_limit = self.limits.max_instance_bytes;
        let config_json = r.config_json;
        let env_id = r.env_id.clone();
        // Building instances runs env code (and parses up to a message of JSON): on the blocking
        // pool like every other call's env work.
        let built = run_blocking(&self.env_work, deadline, move || {
            let config: Value = if config_json.trim().is_empty() {
                Value::Object(Default::default())
            } else {
                serde_json::from_str(&config_json)
                    .map_err(|e| ApiError::invalid(format!("config_json is not JSON: {e}")))?
            };
            // One instance gives the spec and the memory bound (its own size is bounded by
            // the config's valid ranges); the bound and the reply sizes are checked before the
            // other instances, the batch buffers and the handle are allocated.
            let first = entry.make(&config)?;
            let bytes = first.memory_bound();
            if bytes > instance_limit {
                return Err(ApiError::over_limit(format!(
                    "one {env_id} instance under this config may hold up to {bytes} bytes (its memory bound), over --max-instance-bytes {instance_limit}; shrink the config's sizes and counts"
                )));
            }
            let spec = first.spec().clone();
            let worst = step_reply_bound(&spec, num_envs);
            if worst > limit {
                return Err(ApiError::over_limit(format!(
                    "a Step reply of {num_envs} × {} ({} observation floats each) can take {worst} bytes, over the message limit of {limit}; use fewer instances per handle",
                    env_id,
                    spec.obs_dim()
                )));
            }
            let mut envs = Vec::with_capacity(num_envs);
            envs.push(first);
            for _ in 1..num_envs {
                envs.push(entry.make(&config)?);
            }
            let envs = LocalVecEnv::new(envs)?;
            let batch = Batch::new(&spec, num_envs);
            Ok::<_, ApiError>((config, spec, envs, batch, reservation))
        })
        .await
        .map_err(|e| e.into_error("Make", "no handle was made"))??;
        let (config, spec, envs, batch, reservation) = built;
        let spec_pb = spec_to_pb(&spec);
        let id = new_handle_id();
        let handle = Arc::new(Handle {
            id: id.clone(),
            tenant: caller.tenant.clone(),
            env_id: r.env_id.clone(),
            config,
            num_envs,
            spec_pb: spec_pb.clone(),
            last_used_ms: AtomicU64::new(self.now_ms()),
            closed: AtomicBool::new(false),
            step_work_ns: AtomicU64::new(u64::MAX),
            state: Arc::new(tokio::sync::Mutex::new(HandleState {
                _reservation: reservation,
                batch,
                envs,
                actions: Vec::with_capacity(num_envs * spec.action_dim()),
                pending_seed: r.seed,
                probe: None,
            })),
            spec,
        });
        self.handles
            .lock()
            .expect("handles lock")
            .insert(id.clone(), handle);
        self.metrics
            .set_live(self.live_instances(), self.live_handles());
        tracing::info!(handle = %id, env_id = %r.env_id, num_envs, "made");
        Ok(pb::MakeResponse {
            handle: id,
            spec: Some(spec_pb),
            num_envs: num_envs as u32,
        })
    }

    /// Runs `work` on the handle's state, on tokio's blocking pool (never on an I/O thread, so
    /// no env call, however slow, stalls the transports, `/healthz` or other handles), within
    /// `deadline`. With `estimate` (Steps: the handle's decaying maximum of its work time) under
    /// [`INLINE_WORK`], the work runs here instead, and its time updates the estimate. Calls on one handle queue on its lock, so they run one at a time.
    ///
    /// Past the deadline the call answers DEADLINE_EXCEEDED. Env work cannot be interrupted, so:
    /// a call still waiting for the lock never runs (nothing changed); a `Read` (Cost, Rollout,
    /// ComputeReward, Snapshot, Render: they change no state) leaves the handle usable, its later
    /// calls queueing behind the work until it ends (Cost stops at its next candidate, Rollout
    /// at its next plan, ComputeReward at its next chunk of goals); a `Write` (Reset, Step,
    /// Restore) has an unknown outcome, so the handle is closed and its instances are freed
    /// when the work ends.
    async fn with_state<T, F>(
        &self,
        handle: &Arc<Handle>,
        deadline: Instant,
        access: Access,
        estimate: Option<&AtomicU64>,
        work: F,
    ) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&mut HandleState, &Stop) -> Result<T, ApiError> + Send + 'static,
    {
        let mut guard =
            match tokio::time::timeout_at(deadline.into(), handle.state.clone().lock_owned()).await
            {
                Ok(guard) => guard,
                Err(_) => {
                    return Err(ApiError::new(
                        Code::DeadlineExceeded,
                        "the call waited its whole deadline for the handle's earlier calls and did not run; the handle is unchanged",
                    ))
                }
            };
        if handle.closed.load(Ordering::SeqCst) {
            return Err(ApiError::new(
                Code::NotFound,
                format!("handle `{}` was closed while this call waited", handle.id),
            ));
        }
        let stop = Stop {
            deadline,
            abandoned: Arc::new(AtomicBool::new(false)),
        };
        let worker_stop = stop.clone();
        // If this future is dropped while the work runs (the client cancelled, went away, or its
        // own deadline ended the stream), the outcome is as unknown as after an overrun.
        let mut watch = Watch {
            hub: self,
            handle,
            access,
            abandoned: stop.abandoned.clone(),
            answered: false,
        };
        let inline =
            estimate.is_some_and(|e| e.load(Ordering::Relaxed) <= INLINE_WORK.as_nanos() as u64);
        let timed = move || {
            let started = Instant::now();
            let result = work(&mut guard, &worker_stop);
            (result, started.elapsed())
        };
        let outcome = if inline {
            // The work is microseconds: run it here; a panic still retires the handle.
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(timed))
                .map_err(|p| Abandoned::Panicked(panic_message(p.as_ref())))
        } else {
            run_blocking(&self.env_work, deadline, timed).await
        };
        let outcome = outcome.map(|(result, took)| {
            if let Some(estimate) = estimate {
                let took = took.as_nanos().min(u64::MAX as u128 - 1) as u64;
                let before = estimate.load(Ordering::Relaxed);
                let decayed = if before == u64::MAX {
                    0
                } else {
                    before - before / 8
                };
                estimate.store(took.max(decayed), Ordering::Relaxed);
            }
            result
        });
        watch.answered = true;
        drop(watch);
        match outcome {
            Ok(result) => result,
            Err(Abandoned::Panicked(e)) => {
                self.retire(handle, "a call on it panicked");
                Err(ApiError::new(
                    Code::Internal,
                    format!("env work failed ({e}); the handle is closed"),
                ))
            }
            Err(Abandoned::Overran) => match access {
                Access::Read => Err(ApiError::new(
                    Code::DeadlineExceeded,
                    "the call overran its deadline; it changes no state, and the handle stays usable",
                )),
                Access::Write => {
                    self.retire(handle, "a call on it overran its deadline");
                    Err(ApiError::new(
                        Code::DeadlineExceeded,
                        format!(
                            "the call overran its deadline with its outcome unknown, so handle `{}` is closed",
                            handle.id
                        ),
                    ))
                }
            },
        }
    }

    async fn reset(
        &self,
        caller: &Caller,
        r: pb::ResetRequest,
        deadline: Instant,
    ) -> Result<pb::ResetResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let (n, o, k) = (h.num_envs, h.spec.obs_dim(), h.spec.num_info());
        self.with_state(&h, deadline, Access::Write, None, move |s, _| {
            let seed = r.seed.or(s.pending_seed);
            s.envs.reset(seed, &mut s.batch)?;
            s.pending_seed = None;
            Ok(pb::ResetResponse {
                observations: Some(tensor::encode(&[n, o], &s.batch.obs)),
                infos: Some(tensor::encode(&[n, k], &s.batch.info)),
            })
        })
        .await
    }

    async fn step(
        &self,
        caller: &Caller,
        r: pb::StepRequest,
        deadline: Instant,
    ) -> Result<pb::StepResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let (n, a, o, c, k) = (
            h.num_envs,
            h.spec.action_dim(),
            h.spec.obs_dim(),
            h.spec.num_costs(),
            h.spec.num_info(),
        );
        let actions = r
            .actions
            .ok_or_else(|| ApiError::invalid("actions are missing"))?;
        let response = self
            .with_state(
                &h,
                deadline,
                Access::Write,
                Some(&h.step_work_ns),
                move |s, _| {
                    decode_rows(&actions, n, a, "actions", &mut s.actions)?;
                    s.envs.step(&s.actions, &mut s.batch)?;
                    let b = &s.batch;
                    let final_indices: Vec<u32> = (0..n)
                        .filter(|&i| b.has_final[i])
                        .map(|i| i as u32)
                        .collect();
                    let mut final_obs = Vec::with_capacity(final_indices.len() * o);
                    let mut final_info = Vec::with_capacity(final_indices.len() * k);
                    for &i in &final_indices {
                        final_obs.extend_from_slice(b.final_obs_row(i as usize));
                        final_info.extend_from_slice(b.final_info_row(i as usize));
                    }
                    let m = final_indices.len();
                    Ok(pb::StepResponse {
                        observations: Some(tensor::encode(&[n, o], &b.obs)),
                        rewards: Some(tensor::encode(&[n], &b.rewards)),
                        costs: Some(tensor::encode(&[n, c], &b.costs)),
                        terminated: b.terminated.clone(),
                        truncated: b.truncated.clone(),
                        infos: Some(tensor::encode(&[n, k], &b.info)),
                        final_indices,
                        final_observations: Some(tensor::encode(&[m, o], &final_obs)),
                        final_infos: Some(tensor::encode(&[m, k], &final_info)),
                    })
                },
            )
            .await?;
        self.metrics.add_steps(&h.env_id, n as u64);
        Ok(response)
    }

    async fn cost(
        &self,
        caller: &Caller,
        r: pb::CostRequest,
        deadline: Instant,
    ) -> Result<pb::CostResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let (a, c, k) = (h.spec.action_dim(), h.spec.num_costs(), h.spec.num_info());
        let candidates = r
            .candidate_actions
            .ok_or_else(|| ApiError::invalid("candidate_actions are missing"))?;
        let m = candidates.shape.first().copied().unwrap_or(0) as usize;
        if m == 0 || m > MAX_CANDIDATES {
            return Err(ApiError::invalid(format!(
                "candidate_actions must have 1..={MAX_CANDIDATES} rows, got {m}"
            )));
        }
        let reply = 4 * m * (c + k) + 64;
        if reply > self.limits.max_message_bytes {
            return Err(ApiError::over_limit(format!(
                "the costs and infos of {m} candidates take {reply} bytes, over the message limit of {}; ask in smaller batches",
                self.limits.max_message_bytes
            )));
        }
        let mut rows = Vec::new();
        decode_rows(&candidates, m, a, "candidate_actions", &mut rows)?;
        if !r.snapshots.is_empty() && r.snapshots.len() != m {
            return Err(ApiError::invalid(format!(
                "{} snapshots for {m} candidate actions: give one per candidate, or none",
                r.snapshots.len()
            )));
        }
        let index = check_index(r.index, h.num_envs)?;
        let entry = *self.registry.get(&h.env_id)?;
        let config = h.config.clone();
        self.with_state(&h, deadline, Access::Read, None, move |s, stop| {
            let mut costs = vec![0.0; m * c];
            let mut infos = vec![0.0; m * k];
            if !r.snapshots.is_empty() && s.probe.is_none() {
                s.probe = Some(entry.make(&config)?);
            }
            for j in 0..m {
                // Cost changes no state, so it can stop between candidates: a call past its
                // deadline, or whose caller went away, gives its worker back within one.
                if stop.now() {
                    return Err(ApiError::new(
                        Code::DeadlineExceeded,
                        format!("the deadline passed after {j} of {m} candidates; nothing changed"),
                    ));
                }
                let (action, cost, info) = (
                    &rows[j * a..(j + 1) * a],
                    &mut costs[j * c..(j + 1) * c],
                    &mut infos[j * k..(j + 1) * k],
                );
                match (r.snapshots.get(j), s.probe.as_mut()) {
                    (Some(snapshot), Some(probe)) => {
                        probe.restore(snapshot)?;
                        probe.cost(action, cost, info)?;
                    }
                    _ => s.envs.envs_mut()[index].cost(action, cost, info)?,
                }
            }
            Ok(pb::CostResponse {
                costs: Some(tensor::encode(&[m, c], &costs)),
                infos: Some(tensor::encode(&[m, k], &infos)),
            })
        })
        .await
    }

    /// [`Env::rollout`](hardline_envs::Env::rollout) for m plans, from live instances or
    /// snapshots. Everything a caller sends is checked (sizes, indices, backup, every action)
    /// and the reply's size bounded before any env work; the work stops between plans at the
    /// deadline, and changes no state.
    async fn rollout(
        &self,
        caller: &Caller,
        r: pb::RolloutRequest,
        deadline: Instant,
    ) -> Result<pb::RolloutResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let spec = h.spec.clone();
        let (a, c, ki) = (spec.action_dim(), spec.num_costs(), spec.num_info());
        if !r.snapshots.is_empty() && !r.indices.is_empty() {
            return Err(ApiError::invalid(
                "give the instances to roll out from (indices) or snapshots, not both",
            ));
        }
        let from_snapshots = !r.snapshots.is_empty();
        let indices = if from_snapshots {
            vec![]
        } else if r.indices.is_empty() {
            vec![0]
        } else {
            r.indices
                .iter()
                .map(|&i| check_index(i, h.num_envs))
                .collect::<Result<Vec<_>, _>>()?
        };
        let m = if from_snapshots {
            r.snapshots.len()
        } else {
            indices.len()
        };
        let (k, steps) = (r.candidates as usize, r.horizon as usize);
        // Candidates in the reply: the backup's own one too when asked for.
        let k_out = k.saturating_add(usize::from(r.include_backup));
        let total = m.saturating_mul(k_out).saturating_mul(steps);
        if k == 0 || steps == 0 || total > MAX_ROLLOUT_STEPS {
            return Err(ApiError::invalid(format!(
                "a rollout needs 1 ≤ candidates, 1 ≤ horizon and plans × candidates × horizon ≤ \
                 {MAX_ROLLOUT_STEPS}; got {m} × {k_out} × {steps}"
            )));
        }
        let reply = total * (4 * (a + 1 + c + ki) + 2) + 5 * m * k_out + 256;
        if reply > self.limits.max_message_bytes {
            return Err(ApiError::over_limit(format!(
                "the rollout's reply would take {reply} bytes, over the message limit of {}; \
                 ask for fewer plans, candidates or steps",
                self.limits.max_message_bytes
            )));
        }
        let per_plan = if r.backup.is_some() { k } else { k * steps };
        let actions = r
            .actions
            .ok_or_else(|| ApiError::invalid("actions are missing"))?;
        let shape: Vec<u32> = if r.backup.is_some() {
            vec![m as u32, k as u32, a as u32]
        } else {
            vec![m as u32, k as u32, steps as u32, a as u32]
        };
        if actions.shape != shape && actions.shape != [(m * per_plan * a) as u32] {
            return Err(ApiError::invalid(format!(
                "actions must have shape {shape:?} ([plans, candidates{}, action_dim]), got {:?}",
                if r.backup.is_some() { "" } else { ", horizon" },
                actions.shape
            )));
        }
        let mut rows = Vec::new();
        tensor::decode_into(&actions, &mut rows)
            .map_err(|e| ApiError::invalid(format!("actions: {e}")))?;
        let shape = PlanShape {
            values: per_plan * a,
            candidates: k,
            horizon: steps,
            backup: r.backup.map(|b| b as usize),
            include_backup: r.include_backup,
        };
        for p in 0..m {
            check_plan(&spec, &shape.plan(&rows, p))?;
        }
        let entry = *self.registry.get(&h.env_id)?;
        let config = h.config.clone();
        let snapshots = r.snapshots;
        self.with_state(&h, deadline, Access::Read, None, move |s, stop| {
            if from_snapshots && s.probe.is_none() {
                s.probe = Some(entry.make(&config)?);
            }
            let mut out = RolloutOutcome::default();
            let mut reply = RolloutReply::with_capacity(total, a, c, ki, m * k_out);
            for p in 0..m {
                if stop.now() {
                    return Err(ApiError::new(
                        Code::DeadlineExceeded,
                        format!("the deadline passed after {p} of {m} plans; nothing changed"),
                    ));
                }
                let plan = shape.plan(&rows, p);
                match (snapshots.get(p), s.probe.as_mut(), indices.get(p)) {
                    (Some(snapshot), Some(probe), _) => {
                        probe.restore(snapshot)?;
                        probe.rollout(&plan, &mut out)?;
                    }
                    (_, _, Some(&i)) => s.envs.envs_mut()[i].rollout(&plan, &mut out)?,
                    _ => return Err(ApiError::new(Code::Internal, "a plan without a source")),
                }
                reply.push(&out);
            }
            Ok(reply.finish([m, k_out, steps], a, c, ki))
        })
        .await
    }

    /// [`Env::compute_reward`] of N goal pairs, answered by the handle's first instance (every
    /// instance has the same config, and the reward depends on nothing else); N = 0 asks
    /// whether the env answers at all, as a learner does before training. The goals are
    /// checked (a goal env, N × goal_dim finite values each) before any env work; the work
    /// runs on the blocking pool behind the handle's earlier calls, stops between chunks at the
    /// deadline, and changes no state.
    async fn compute_reward(
        &self,
        caller: &Caller,
        r: pb::ComputeRewardRequest,
        deadline: Instant,
    ) -> Result<pb::ComputeRewardResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let layout = GoalLayout::of(&h.spec.observation_space)
            .map_err(|_| ApiError::from(hardline_envs::not_a_goal_env(&h.env_id)))?;
        let g = layout.goal_dim();
        let (achieved, desired) = match (r.achieved, r.desired) {
            (Some(a), Some(d)) => (a, d),
            _ => {
                return Err(ApiError::invalid(
                    "achieved and desired goals are both needed",
                ))
            }
        };
        // N from `achieved`'s shape; both tensors are then checked against [N, goal_dim].
        let n = match achieved.shape.as_slice() {
            [flat] => (*flat as usize).checked_div(g).unwrap_or(0),
            [rows, ..] => *rows as usize,
            [] => 0,
        };
        if n > MAX_GOALS {
            return Err(ApiError::invalid(format!(
                "ComputeReward takes 0..={MAX_GOALS} goal pairs of {g} values (achieved and desired [N, {g}]), got achieved of shape {:?}",
                achieved.shape
            )));
        }
        let mut a = Vec::new();
        let mut d = Vec::new();
        decode_rows(&achieved, n, g, "achieved", &mut a)?;
        decode_rows(&desired, n, g, "desired", &mut d)?;
        for (what, values) in [("achieved", &a), ("desired", &d)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(ApiError::invalid(format!(
                    "{what}[{}][{}] is {}: goals must be finite",
                    i / g.max(1),
                    i % g.max(1),
                    values[i]
                )));
            }
        }
        self.with_state(&h, deadline, Access::Read, None, move |s, stop| {
            let env = &s.envs.envs_mut()[0];
            let mut rewards = vec![0.0; n];
            if n == 0 {
                // No pairs: whether the env answers at all (its own refusal, or nothing).
                env.compute_reward(&[], &[], &mut [])?;
            }
            for (c, out) in rewards.chunks_mut(GOAL_CHUNK).enumerate() {
                if stop.now() {
                    return Err(ApiError::new(
                        Code::DeadlineExceeded,
                        format!(
                            "the deadline passed after {} of {n} goal pairs; nothing changed",
                            c * GOAL_CHUNK
                        ),
                    ));
                }
                let rows = c * GOAL_CHUNK * g..(c * GOAL_CHUNK + out.len()) * g;
                env.compute_reward(&a[rows.clone()], &d[rows], out)?;
            }
            Ok(pb::ComputeRewardResponse {
                rewards: Some(tensor::encode(&[n], &rewards)),
            })
        })
        .await
    }

    async fn snapshot(
        &self,
        caller: &Caller,
        r: pb::SnapshotRequest,
        deadline: Instant,
    ) -> Result<pb::SnapshotResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let index = check_index(r.index, h.num_envs)?;
        self.with_state(&h, deadline, Access::Read, None, move |s, _| {
            Ok(pb::SnapshotResponse {
                snapshot: s.envs.envs_mut()[index].snapshot().into(),
            })
        })
        .await
    }

    async fn restore(
        &self,
        caller: &Caller,
        r: pb::RestoreRequest,
        deadline: Instant,
    ) -> Result<pb::RestoreResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let index = check_index(r.index, h.num_envs)?;
        self.with_state(&h, deadline, Access::Write, None, move |s, _| {
            s.envs.envs_mut()[index].restore(&r.snapshot)?;
            Ok(pb::RestoreResponse {})
        })
        .await
    }

    async fn render(
        &self,
        caller: &Caller,
        r: pb::RenderRequest,
        deadline: Instant,
    ) -> Result<pb::RenderResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let index = check_index(r.index, h.num_envs)?;
        let side = |v: u32| if v == 0 { DEFAULT_RENDER_SIDE } else { v };
        let (width, height) = (side(r.width), side(r.height));
        self.with_state(&h, deadline, Access::Read, None, move |s, _| {
            let image = s.envs.envs_mut()[index].render(width, height)?;
            Ok(pb::RenderResponse {
                png: image.to_png().into(),
                width,
                height,
            })
        })
        .await
    }

    fn close(&self, caller: &Caller, r: pb::CloseRequest) -> Result<pb::CloseResponse, ApiError> {
        self.handle(caller, &r.handle)?;
        self.remove(&r.handle);
        tracing::info!(handle = %r.handle, "closed");
        Ok(pb::CloseResponse {})
    }

    /// Takes a handle out of the registry; its instances count until its state is dropped
    /// (at once, unless env work is still running on it).
    fn remove(&self, id: &str) -> bool {
        let removed = self.handles.lock().expect("handles lock").remove(id);
        let found = removed.is_some();
        if let Some(h) = removed {
            h.closed.store(true, Ordering::SeqCst);
        }
        self.metrics
            .set_live(self.live_instances(), self.live_handles());
        found
    }

    /// Closes a handle whose state can no longer be vouched for.
    fn retire(&self, handle: &Handle, why: &str) {
        if self.remove(&handle.id) {
            tracing::warn!(handle = %handle.id, "closed the handle: {why}");
        }
    }

    /// Closes every handle idle for longer than the idle timeout and not in use right now.
    pub fn reclaim_idle(&self) -> usize {
        let cutoff = self
            .now_ms()
            .saturating_sub(self.limits.idle_timeout.as_millis() as u64);
        let idle: Vec<String> = self
            .handles
            .lock()
            .expect("handles lock")
            .iter()
            .filter(|(_, h)| {
                h.last_used_ms.load(Ordering::Relaxed) < cutoff && h.state.try_lock().is_ok()
            })
            .map(|(id, _)| id.clone())
            .collect();
        let mut reclaimed = 0;
        for id in idle {
            if self.remove(&id) {
                reclaimed += 1;
                tracing::info!(handle = %id, idle_timeout_ms = self.limits.idle_timeout.as_millis() as u64, "reclaimed idle handle");
            }
        }
        reclaimed
    }
}

/// Whether a call changes a handle's state (so an overrun leaves its outcome unknown).
#[derive(Clone, Copy)]
enum Access {
    Read,
    Write,
}

/// When env work that can stop early should: its deadline passed, or nobody waits for it.
#[derive(Clone)]
struct Stop {
    deadline: Instant,
    abandoned: Arc<AtomicBool>,
}

impl Stop {
    fn now(&self) -> bool {
        self.abandoned.load(Ordering::Relaxed) || Instant::now() >= self.deadline
    }
}

/// Marks a call's work abandoned when the call ends, and closes the handle if a
/// state-changing call ends (is dropped) before its work answered.
struct Watch<'a> {
    hub: &'a Hub,
    handle: &'a Handle,
    access: Access,
    abandoned: Arc<AtomicBool>,
    answered: bool,
}

impl Drop for Watch<'_> {
    fn drop(&mut self) {
        self.abandoned.store(true, Ordering::Relaxed);
        if !self.answered && matches!(self.access, Access::Write) {
            self.hub
                .retire(self.handle, "its caller went away while a call on it ran");
        }
    }
}

/// Why blocking-pool work gave no result.
enum Abandoned {
    /// The deadline passed first; the work runs on to its end, its result dropped.
    Overran,
    Panicked(String),
}

impl Abandoned {
    fn into_error(self, call: &str, outcome: &str) -> ApiError {
        match self {
            Abandoned::Overran => ApiError::new(
                Code::DeadlineExceeded,
                format!("{call} overran its deadline; {outcome}"),
            ),
            Abandoned::Panicked(e) => {
                ApiError::new(Code::Internal, format!("{call} failed ({e}); {outcome}"))
            }
        }
    }
}

/// Runs `work` on tokio's blocking pool and waits for it until `deadline`. `running` counts the
/// work until it ends, also after the caller stopped waiting.
async fn run_blocking<T: Send + 'static>(
    running: &Arc<AtomicUsize>,
    deadline: Instant,
    work: impl FnOnce() -> T + Send + 'static,
) -> Result<T, Abandoned> {
    struct Running(Arc<AtomicUsize>);
    impl Drop for Running {
        fn drop(&mut self) {
            self.0.fetch_sub(1, Ordering::SeqCst);
        }
    }
    running.fetch_add(1, Ordering::SeqCst);
    let counted = Running(running.clone());
    let task = tokio::task::spawn_blocking(move || {
        let _counted = counted;
        work()
    });
    match tokio::time::timeout_at(deadline.into(), task).await {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => Err(Abandoned::Panicked(e.to_string())),
        Err(_) => Err(Abandoned::Overran),
    }
}

/// What a panic said, as the blocking pool's join error would.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let text = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".into());
    format!("panicked: {text}")
}

/// A call in the hub's in-flight table for as long as it is dispatched (also if its future is
/// dropped).
struct InFlight<'a> {
    hub: &'a Hub,
    seq: u64,
}

impl<'a> InFlight<'a> {
    fn register(hub: &'a Hub, name: &'static str, handle: String) -> Self {
        let seq = hub.next_call.fetch_add(1, Ordering::Relaxed);
        hub.in_flight
            .lock()
            .expect("in-flight lock")
            .insert(seq, (name, handle));
        Self { hub, seq }
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.hub
            .in_flight
            .lock()
            .expect("in-flight lock")
            .remove(&self.seq);
    }
}

/// What every plan of one Rollout request shares; plan `p` is its `p`-th run of action values.
#[derive(Clone, Copy)]
struct PlanShape {
    /// Action values per plan.
    values: usize,
    candidates: usize,
    horizon: usize,
    backup: Option<usize>,
    include_backup: bool,
}

impl PlanShape {
    fn plan<'a>(&self, rows: &'a [f32], p: usize) -> RolloutPlan<'a> {
        RolloutPlan {
            actions: &rows[p * self.values..(p + 1) * self.values],
            candidates: self.candidates,
            horizon: self.horizon,
            backup: self.backup,
            include_backup: self.include_backup,
        }
    }
}

/// A Rollout reply being gathered, plan by plan.
struct RolloutReply {
    actions: Vec<f32>,
    rewards: Vec<f32>,
    costs: Vec<f32>,
    infos: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    lengths: Vec<u32>,
}

impl RolloutReply {
    fn with_capacity(steps: usize, a: usize, c: usize, k: usize, candidates: usize) -> Self {
        Self {
            actions: Vec::with_capacity(steps * a),
            rewards: Vec::with_capacity(steps),
            costs: Vec::with_capacity(steps * c),
            infos: Vec::with_capacity(steps * k),
            terminated: Vec::with_capacity(steps),
            truncated: Vec::with_capacity(steps),
            lengths: Vec::with_capacity(candidates),
        }
    }

    fn push(&mut self, out: &RolloutOutcome) {
        self.actions.extend_from_slice(&out.actions);
        self.rewards.extend_from_slice(&out.rewards);
        self.costs.extend_from_slice(&out.costs);
        self.infos.extend_from_slice(&out.info);
        self.terminated.extend_from_slice(&out.terminated);
        self.truncated.extend_from_slice(&out.truncated);
        self.lengths.extend_from_slice(&out.lengths);
    }

    fn finish(self, [m, k, h]: [usize; 3], a: usize, c: usize, i: usize) -> pb::RolloutResponse {
        pb::RolloutResponse {
            actions: Some(tensor::encode(&[m, k, h, a], &self.actions)),
            rewards: Some(tensor::encode(&[m, k, h], &self.rewards)),
            costs: Some(tensor::encode(&[m, k, h, c], &self.costs)),
            infos: Some(tensor::encode(&[m, k, h, i], &self.infos)),
            terminated: self.terminated,
            truncated: self.truncated,
            lengths: self.lengths,
        }
    }
}

/// What a Session answer adds around a reply: its request id and the oneof's tag and length.
const SESSION_OVERHEAD: usize = 32;

/// The most bytes a Step reply of `n` instances can take on the wire: observations and infos
/// twice (every instance may also report its final ones), rewards, costs, two bool flags, a
/// final index each, and the tensors' shapes and tags.
pub(crate) fn step_reply_bound(spec: &EnvSpec, n: usize) -> usize {
    let (o, c, k) = (spec.obs_dim(), spec.num_costs(), spec.num_info());
    n.saturating_mul(4 * (2 * o + 2 * k + c + 1) + 2 + 5)
        .saturating_add(512)
}

/// Handles are what `new_handle_id` makes: 32 lowercase hex digits.
pub(crate) fn is_handle_id(id: &str) -> bool {
    id.len() == 32 && id.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

fn check_index(index: u32, num_envs: usize) -> Result<usize, ApiError> {
    let i = index as usize;
    if i < num_envs {
        Ok(i)
    } else {
        Err(ApiError::invalid(format!(
            "index {i} is out of range: the handle has {num_envs} instance(s)"
        )))
    }
}

/// Decodes a [rows, cols] tensor (a flat [rows·cols] one is accepted too) into `out`.
fn decode_rows(
    t: &pb::Tensor,
    rows: usize,
    cols: usize,
    what: &str,
    out: &mut Vec<f32>,
) -> Result<(), ApiError> {
    let shape_ok = t.shape == [rows as u32, cols as u32] || t.shape == [(rows * cols) as u32];
    if !shape_ok {
        return Err(ApiError::invalid(format!(
            "{what} must have shape [{rows}, {cols}], got {:?}",
            t.shape
        )));
    }
    tensor::decode_into(t, out).map_err(|e| ApiError::invalid(format!("{what}: {e}")))
}

fn new_handle_id() -> String {
    format!("{:032x}", rand::random::<u128>())
}

fn call_name(call: &Call) -> &'static str {
    match call {
        Call::ServerInfo(_) => "ServerInfo",
        Call::ListEnvs(_) => "ListEnvs",
        Call::Make(_) => "Make",
        Call::Reset(_) => "Reset",
        Call::Step(_) => "Step",
        Call::Cost(_) => "Cost",
        Call::Rollout(_) => "Rollout",
        Call::ComputeReward(_) => "ComputeReward",
        Call::Snapshot(_) => "Snapshot",
        Call::Restore(_) => "Restore",
        Call::Render(_) => "Render",
        Call::Close(_) => "Close",
    }
}

/// The handle a call addresses, if any.
pub(crate) fn call_handle(call: &Call) -> Option<&str> {
    match call {
        Call::Reset(r) => Some(&r.handle),
        Call::Step(r) => Some(&r.handle),
        Call::Cost(r) => Some(&r.handle),
        Call::Rollout(r) => Some(&r.handle),
        Call::ComputeReward(r) => Some(&r.handle),
        Call::Snapshot(r) => Some(&r.handle),
        Call::Restore(r) => Some(&r.handle),
        Call::Render(r) => Some(&r.handle),
        Call::Close(r) => Some(&r.handle),
        Call::ServerInfo(_) | Call::ListEnvs(_) | Call::Make(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CALLER: Caller = Caller { tenant: None };

    fn make(n: u32) -> Call {
        Call::Make(pb::MakeRequest {
            env_id: "hazard-point-v0".into(),
            config_json: "{}".into(),
            num_envs: n,
            seed: Some(1),
        })
    }

    /// SIGTERM's first step: Make is refused UNAVAILABLE (HTTP 503) and reserves nothing,
    /// while the handles that exist go on stepping until the server exits.
    #[tokio::test]
    async fn a_draining_hub_refuses_make_and_keeps_serving_its_handles() {
        let hub = Hub::new(Limits::default(), false).unwrap();
        let Reply::Make(made) = hub.dispatch(&CALLER, make(2), None).await.unwrap() else {
            panic!("Make answers Make");
        };
        let reset = Call::Reset(pb::ResetRequest {
            handle: made.handle.clone(),
            seed: Some(1),
        });
        hub.dispatch(&CALLER, reset, None).await.unwrap();
        hub.drain();
        let e = hub.dispatch(&CALLER, make(3), None).await.unwrap_err();
        assert_eq!(
            (e.code, e.code.grpc(), e.code.http()),
            (Code::Unavailable, tonic::Code::Unavailable, 503)
        );
        assert!(e.message.contains("draining"), "{e:?}");
        assert_eq!(
            hub.live_instances.load(Ordering::SeqCst),
            2,
            "nothing reserved"
        );
        let step = Call::Step(pb::StepRequest {
            handle: made.handle,
            actions: Some(tensor::encode(&[2, 2], &[0.0; 4])),
        });
        assert!(matches!(
            hub.dispatch(&CALLER, step, None).await,
            Ok(Reply::Step(_))
        ));
    }

    /// `handles_of` lists the caller's tenant's handles only, and listing is not use: the
    /// idle clock of a listed handle keeps running.
    #[tokio::test]
    async fn handles_are_listed_per_tenant_without_refreshing_them() {
        let hub = Hub::new(Limits::default(), true).unwrap();
        let alice = Caller {
            tenant: Some("alice".into()),
        };
        let bob = Caller {
            tenant: Some("bob".into()),
        };
        let Reply::Make(made) = hub.dispatch(&alice, make(3), None).await.unwrap() else {
            panic!("Make answers Make");
        };
        assert!(hub.handles_of(&bob).is_empty());
        assert!(hub.handles_of(&CALLER).is_empty(), "no tenant is not alice");
        let listed = hub.handles_of(&alice);
        assert_eq!(listed.len(), 1);
        assert_eq!(
            (
                listed[0].id.as_str(),
                listed[0].env_id.as_str(),
                listed[0].num_envs
            ),
            (made.handle.as_str(), "hazard-point-v0", 3)
        );
        std::thread::sleep(Duration::from_millis(20));
        let again = hub.handles_of(&alice);
        assert!(again[0].idle >= listed[0].idle + Duration::from_millis(20));
    }
}
