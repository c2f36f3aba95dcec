//! The session registry behind both transports: handles, limits, and one dispatch path for every
//! call. gRPC and HTTP only translate their wire format into `Call`s and back.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hardline_envs::{Batch, Env, EnvSpec, LocalVecEnv, Registry, VecEnv};
use hardline_proto::tensor;
use hardline_proto::v1 as pb;
use pb::session_request::Call;
use pb::session_response::Result as Reply;
use serde_json::Value;

use crate::auth::Caller;
use crate::convert::spec_to_pb;
use crate::error::{ApiError, Code};
use crate::metrics::Metrics;

/// Limits the server enforces; each has a flag in `env-server`.
#[derive(Debug, Clone)]
pub struct Limits {
    pub max_instances: usize,
    pub max_instances_per_handle: usize,
    pub max_message_bytes: usize,
    pub idle_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_instances: 65_536,
            max_instances_per_handle: 4096,
            max_message_bytes: 16 << 20,
            idle_timeout: Duration::from_secs(600),
        }
    }
}

/// A call whose previous call on the same handle took longer than this runs on tokio's blocking
/// pool, so a slow env or a large batch never stalls the runtime's I/O threads; fast calls
/// (microseconds, the common case) run inline, which is cheaper than a thread hop.
const BLOCKING_AFTER: Duration = Duration::from_micros(200);

/// Most candidate actions one Cost call may score.
const MAX_CANDIDATES: usize = 1 << 16;

/// Default render size, pixels.
const DEFAULT_RENDER_SIDE: u32 = 600;

struct HandleState {
    envs: LocalVecEnv,
    batch: Batch,
    actions: Vec<f32>,
    /// Make's seed, used by the first Reset that gives none.
    pending_seed: Option<u64>,
    /// A spare instance for scoring candidates at snapshots, built on first use.
    probe: Option<Box<dyn Env>>,
}

struct Handle {
    tenant: Option<Arc<str>>,
    env_id: String,
    config: Value,
    num_envs: usize,
    spec: EnvSpec,
    spec_pb: pb::EnvSpec,
    /// Milliseconds since the hub started, at the last call.
    last_used_ms: AtomicU64,
    /// How long the last call's env work took, nanoseconds (picks inline vs blocking pool).
    last_work_ns: AtomicU64,
    state: Arc<tokio::sync::Mutex<HandleState>>,
}

pub struct Hub {
    registry: Registry,
    listing: pb::ListEnvsResponse,
    handles: Mutex<HashMap<String, Arc<Handle>>>,
    live_instances: AtomicUsize,
    limits: Limits,
    auth_enabled: bool,
    started: Instant,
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
            live_instances: AtomicUsize::new(0),
            limits,
            auth_enabled,
            started: Instant::now(),
            metrics: Metrics::default(),
        })
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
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

    /// Runs one call for `caller`: the single path both transports use, with its metrics and log
    /// span.
    pub async fn dispatch(&self, caller: &Caller, call: Call) -> Result<Reply, ApiError> {
        let name = call_name(&call);
        let started = Instant::now();
        let handle_id = call_handle(&call).unwrap_or_default().to_string();
        let span = tracing::debug_span!("call", call = name, handle = %handle_id);
        let _enter = span.enter();
        let result = match call {
            Call::ServerInfo(_) => Ok(Reply::ServerInfo(self.server_info())),
            Call::ListEnvs(_) => Ok(Reply::ListEnvs(self.listing.clone())),
            Call::Make(r) => self.make(caller, r).map(Reply::Make),
            Call::Reset(r) => self.reset(caller, r).await.map(Reply::Reset),
            Call::Step(r) => self.step(caller, r).await.map(Reply::Step),
            Call::Cost(r) => self.cost(caller, r).await.map(Reply::Cost),
            Call::Snapshot(r) => self.snapshot(caller, r).await.map(Reply::Snapshot),
            Call::Restore(r) => self.restore(caller, r).await.map(Reply::Restore),
            Call::Render(r) => self.render(caller, r).await.map(Reply::Render),
            Call::Close(r) => self.close(caller, r).map(Reply::Close),
        };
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
            }),
        }
    }

    /// The handle, if it exists and belongs to the caller; marks it used.
    fn handle(&self, caller: &Caller, id: &str) -> Result<Arc<Handle>, ApiError> {
        let handle = self
            .handles
            .lock()
            .expect("handles lock")
            .get(id)
            .cloned()
            .ok_or_else(|| {
                ApiError::new(
                    Code::NotFound,
                    format!("no handle `{id}`: never made, closed, or reclaimed after idling"),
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
    pub fn spec_of(&self, caller: &Caller, id: &str) -> Result<pb::EnvSpec, ApiError> {
        Ok(self.handle(caller, id)?.spec_pb.clone())
    }

    fn make(&self, caller: &Caller, r: pb::MakeRequest) -> Result<pb::MakeResponse, ApiError> {
        let num_envs = (r.num_envs as usize).max(1);
        let entry = self.registry.get(&r.env_id)?;
        if num_envs > self.limits.max_instances_per_handle {
            return Err(ApiError::new(
                Code::ResourceExhausted,
                format!(
                    "num_envs {num_envs} exceeds the per-handle limit of {}",
                    self.limits.max_instances_per_handle
                ),
            ));
        }
        let config: Value = if r.config_json.trim().is_empty() {
            Value::Object(Default::default())
        } else {
            serde_json::from_str(&r.config_json)
                .map_err(|e| ApiError::invalid(format!("config_json is not JSON: {e}")))?
        };
        // Reserve the instances first so concurrent Makes cannot overshoot the limit together.
        let before = self.live_instances.fetch_add(num_envs, Ordering::SeqCst);
        if before + num_envs > self.limits.max_instances {
            self.live_instances.fetch_sub(num_envs, Ordering::SeqCst);
            return Err(ApiError::new(
                Code::ResourceExhausted,
                format!(
                    "{num_envs} more instances would exceed the server's limit of {} ({before} live); close handles first",
                    self.limits.max_instances
                ),
            ));
        }
        let built = (|| {
            let envs = (0..num_envs)
                .map(|_| entry.make(&config))
                .collect::<Result<Vec<_>, _>>()?;
            LocalVecEnv::new(envs)
        })();
        let envs = match built {
            Ok(envs) => envs,
            Err(e) => {
                self.live_instances.fetch_sub(num_envs, Ordering::SeqCst);
                return Err(e.into());
            }
        };
        let spec = envs.spec().clone();
        let spec_pb = spec_to_pb(&spec);
        let id = new_handle_id();
        let handle = Arc::new(Handle {
            tenant: caller.tenant.clone(),
            env_id: r.env_id.clone(),
            config,
            num_envs,
            spec_pb: spec_pb.clone(),
            last_used_ms: AtomicU64::new(self.now_ms()),
            last_work_ns: AtomicU64::new(0),
            state: Arc::new(tokio::sync::Mutex::new(HandleState {
                batch: Batch::new(&spec, num_envs),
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

    /// Runs `work` on the handle's state: inline while this handle's calls are fast, on the
    /// blocking pool once one was slow. Calls on one handle queue on its lock, so they run one
    /// at a time.
    async fn with_state<T, F>(&self, handle: &Handle, work: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&mut HandleState) -> Result<T, ApiError> + Send + 'static,
    {
        let mut guard = handle.state.clone().lock_owned().await;
        let slow = handle.last_work_ns.load(Ordering::Relaxed) > BLOCKING_AFTER.as_nanos() as u64;
        let timed = move |state: &mut HandleState| {
            let started = Instant::now();
            let result = work(state);
            (result, started.elapsed().as_nanos() as u64)
        };
        let (result, nanos) = if slow {
            tokio::task::spawn_blocking(move || timed(&mut guard))
                .await
                .map_err(|e| ApiError::new(Code::Internal, format!("worker failed: {e}")))?
        } else {
            timed(&mut guard)
        };
        handle.last_work_ns.store(nanos, Ordering::Relaxed);
        result
    }

    async fn reset(
        &self,
        caller: &Caller,
        r: pb::ResetRequest,
    ) -> Result<pb::ResetResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let (n, o, k) = (h.num_envs, h.spec.obs_dim(), h.spec.num_info());
        self.with_state(&h, move |s| {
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
            .with_state(&h, move |s| {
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
            })
            .await?;
        self.metrics.add_steps(&h.env_id, n as u64);
        Ok(response)
    }

    async fn cost(
        &self,
        caller: &Caller,
        r: pb::CostRequest,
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
        self.with_state(&h, move |s| {
            let mut costs = vec![0.0; m * c];
            let mut infos = vec![0.0; m * k];
            if !r.snapshots.is_empty() && s.probe.is_none() {
                s.probe = Some(entry.make(&config)?);
            }
            for j in 0..m {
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

    async fn snapshot(
        &self,
        caller: &Caller,
        r: pb::SnapshotRequest,
    ) -> Result<pb::SnapshotResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let index = check_index(r.index, h.num_envs)?;
        self.with_state(&h, move |s| {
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
    ) -> Result<pb::RestoreResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let index = check_index(r.index, h.num_envs)?;
        self.with_state(&h, move |s| {
            s.envs.envs_mut()[index].restore(&r.snapshot)?;
            Ok(pb::RestoreResponse {})
        })
        .await
    }

    async fn render(
        &self,
        caller: &Caller,
        r: pb::RenderRequest,
    ) -> Result<pb::RenderResponse, ApiError> {
        let h = self.handle(caller, &r.handle)?;
        let index = check_index(r.index, h.num_envs)?;
        let side = |v: u32| if v == 0 { DEFAULT_RENDER_SIDE } else { v };
        let (width, height) = (side(r.width), side(r.height));
        self.with_state(&h, move |s| {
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

    fn remove(&self, id: &str) -> bool {
        let removed = self.handles.lock().expect("handles lock").remove(id);
        if let Some(h) = &removed {
            self.live_instances.fetch_sub(h.num_envs, Ordering::SeqCst);
            self.metrics
                .set_live(self.live_instances(), self.live_handles());
        }
        removed.is_some()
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
        Call::Snapshot(r) => Some(&r.handle),
        Call::Restore(r) => Some(&r.handle),
        Call::Render(r) => Some(&r.handle),
        Call::Close(r) => Some(&r.handle),
        Call::ServerInfo(_) | Call::ListEnvs(_) | Call::Make(_) => None,
    }
}
