//! The HTTP JSON transport, for people with curl. Tensors are plain JSON number arrays, configs
//! plain JSON objects; every route converts to the same `Call` the gRPC service dispatches.

use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use base64::Engine;
use hardline_proto::v1 as pb;
use hardline_proto::{tensor, v1::session_request::Call, v1::session_response::Result as Reply};
use serde::de::DeserializeOwned;
use serde::Deserialize;
use serde_json::{json, Map, Value};

use crate::auth::{Auth, Caller};
use crate::error::{ApiError, Code};
use crate::hub::Hub;
use crate::runs::{RunsDir, MAX_BYTES_PER_REPLY, MAX_LINES_PER_REPLY};

#[derive(Clone)]
struct App {
    hub: Arc<Hub>,
    auth: Arc<Auth>,
    /// `/metrics` answers without a token even with auth on (`--public-introspection`).
    public_metrics: bool,
    /// The training runs `/v1/runs` serves (`--runs-dir`); none: those routes answer NOT_FOUND.
    runs: Option<Arc<RunsDir>>,
}

/// The HTTP routes. With auth on, `/metrics` needs a token too unless `public_metrics`;
/// `/healthz` and the viewer's static pages (`/ui`, which hold no data) are always open.
pub fn router(
    hub: Arc<Hub>,
    auth: Arc<Auth>,
    public_metrics: bool,
    runs: Option<RunsDir>,
) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .merge(crate::ui::router())
        .route("/metrics", get(metrics))
        .route("/v1/info", get(info))
        .route("/v1/handles", get(handles))
        .route("/v1/runs", get(list_runs))
        .route("/v1/runs/{name}/metrics", get(run_metrics))
        .route("/v1/envs", get(list).post(make))
        .route("/v1/envs/{handle}", axum::routing::delete(close))
        .route("/v1/envs/{handle}/reset", post(reset))
        .route("/v1/envs/{handle}/step", post(step))
        .route("/v1/envs/{handle}/cost", post(cost))
        .route("/v1/envs/{handle}/rollout", post(rollout))
        .route("/v1/envs/{handle}/compute_reward", post(compute_reward))
        .route("/v1/envs/{handle}/snapshot", post(snapshot))
        .route("/v1/envs/{handle}/restore", post(restore))
        .route("/v1/envs/{handle}/render.png", get(render))
        .fallback(|| async { ApiError::new(Code::NotFound, "no such route; see /v1/envs") })
        .with_state(App {
            hub,
            auth,
            public_metrics,
            runs: runs.map(Arc::new),
        })
}

/// An error as HTTP: the matching status and `{"code", "message"}`.
impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status =
            StatusCode::from_u16(self.code.http()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        (
            status,
            Json(json!({"code": self.code.name(), "message": self.message})),
        )
            .into_response()
    }
}

enum HttpError {
    Api(ApiError),
    /// A body over the message limit: RESOURCE_EXHAUSTED, sent as 413 Payload Too Large.
    TooLarge(ApiError),
}

impl From<ApiError> for HttpError {
    fn from(e: ApiError) -> Self {
        HttpError::Api(e)
    }
}

impl IntoResponse for HttpError {
    fn into_response(self) -> Response {
        match self {
            HttpError::Api(e) => e.into_response(),
            HttpError::TooLarge(e) => {
                let mut r = e.into_response();
                *r.status_mut() = StatusCode::PAYLOAD_TOO_LARGE;
                r
            }
        }
    }
}

type HttpResult<T> = Result<T, HttpError>;

impl App {
    fn caller(&self, headers: &HeaderMap) -> Result<Caller, ApiError> {
        self.auth.authenticate(
            headers
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok()),
        )
    }

    async fn call(&self, headers: &HeaderMap, call: Call) -> Result<Reply, ApiError> {
        let caller = self.caller(headers)?;
        self.hub.dispatch(&caller, call, None).await
    }

    /// Reads and parses a JSON body of at most the message limit; an empty body is `{}`.
    async fn body<T: DeserializeOwned>(
        &self,
        headers: &HeaderMap,
        body: Body,
    ) -> Result<T, HttpError> {
        let limit = self.hub.limits().max_message_bytes;
        let too_large = || {
            HttpError::TooLarge(ApiError::new(
                Code::ResourceExhausted,
                format!("request body exceeds the limit of {limit} bytes"),
            ))
        };
        let declared = headers
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<usize>().ok());
        if declared.is_some_and(|n| n > limit) {
            return Err(too_large());
        }
        let bytes: Bytes = axum::body::to_bytes(body, limit)
            .await
            .map_err(|_| too_large())?;
        let value: Value = if bytes.iter().all(u8::is_ascii_whitespace) {
            json!({})
        } else {
            serde_json::from_slice(&bytes)
                .map_err(|e| ApiError::invalid(format!("malformed JSON body: {e}")))?
        };
        Ok(serde_json::from_value(value)
            .map_err(|e| ApiError::invalid(format!("invalid request body: {e}")))?)
    }
}

impl App {
    /// Refuses, before the call runs, a reply that could exceed the message limit.
    fn fits(&self, bound: usize, call: &str) -> Result<(), ApiError> {
        let limit = self.hub.limits().max_message_bytes;
        if bound > limit {
            return Err(ApiError::over_limit(format!(
                "a {call} reply of this handle can take {bound} bytes of JSON, over the message limit of {limit}; use gRPC (4 bytes a float) or fewer instances per handle"
            )));
        }
        Ok(())
    }

    /// A JSON reply within the message limit (which holds for responses as for requests).
    fn sized(&self, value: Value) -> HttpResult<Response> {
        let body = serde_json::to_vec(&value)
            .map_err(|e| ApiError::new(Code::Internal, format!("encoding the reply: {e}")))?;
        let limit = self.hub.limits().max_message_bytes;
        if body.len() > limit {
            return Err(ApiError::over_limit(format!(
                "the reply would be {} bytes of JSON, over the message limit of {limit}",
                body.len()
            ))
            .into());
        }
        Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
    }
}

/// The most bytes of JSON a Step (or Reset) reply of `n` instances can take: every float of the
/// gRPC bound as at most 16 characters (`-1.17549435e-38,`), each info value with its key
/// (twice: final infos too), and the booleans, indices and brackets.
fn json_step_bound(spec: &pb::EnvSpec, n: usize) -> usize {
    let (o, c, k) = (
        spec.obs_dim as usize,
        spec.cost_channels.len(),
        spec.info_keys.len(),
    );
    let keys: usize = spec.info_keys.iter().map(|key| key.len() + 4).sum();
    let per_instance = 16 * (2 * o + 2 * k + c + 1) + 2 * keys + 12 + 11 + 16;
    n.saturating_mul(per_instance).saturating_add(512)
}

fn unexpected() -> ApiError {
    ApiError::new(Code::Internal, "dispatch answered another call")
}

async fn metrics(State(app): State<App>, headers: HeaderMap) -> HttpResult<Response> {
    if !app.public_metrics {
        app.caller(&headers)?;
    }
    app.hub
        .metrics
        .set_live(app.hub.live_instances(), app.hub.live_handles());
    let (calls, env_work) = app.hub.in_flight();
    app.hub.metrics.set_in_flight(calls.len(), env_work);
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        app.hub.metrics.render(),
    )
        .into_response())
}

async fn info(State(app): State<App>, headers: HeaderMap) -> HttpResult<Json<Value>> {
    let Reply::ServerInfo(r) = app
        .call(&headers, Call::ServerInfo(pb::ServerInfoRequest {}))
        .await?
    else {
        return Err(unexpected().into());
    };
    let l = r.limits.unwrap_or_default();
    Ok(Json(json!({
        "protocol_version": r.protocol_version,
        "server_version": r.server_version,
        "capabilities": r.capabilities,
        "limits": {
            "max_instances": l.max_instances,
            "max_instances_per_handle": l.max_instances_per_handle,
            "max_message_bytes": l.max_message_bytes,
            "idle_timeout_ms": l.idle_timeout_ms,
            "call_timeout_ms": l.call_timeout_ms,
            "max_instance_bytes": l.max_instance_bytes,
        },
    })))
}

async fn list(State(app): State<App>, headers: HeaderMap) -> HttpResult<Json<Value>> {
    let Reply::ListEnvs(r) = app
        .call(&headers, Call::ListEnvs(pb::ListEnvsRequest {}))
        .await?
    else {
        return Err(unexpected().into());
    };
    let envs: Vec<Value> = r
        .envs
        .iter()
        .map(|e| {
            json!({
                "env_id": e.env_id,
                "description": e.description,
                "default_config": serde_json::from_str::<Value>(&e.default_config_json).unwrap_or(Value::Null),
                "spec": e.spec.as_ref().map(spec_json),
            })
        })
        .collect();
    Ok(Json(json!({ "envs": envs })))
}

/// `GET /v1/handles`: the caller's tenant's live handles (all of them with auth off), as
/// `{"handles": [{"handle", "env_id", "num_envs", "idle_ms"}]}`. Listing is not use: it does
/// not reset a handle's idle clock.
async fn handles(State(app): State<App>, headers: HeaderMap) -> HttpResult<Response> {
    let caller = app.caller(&headers)?;
    let handles: Vec<Value> = app
        .hub
        .handles_of(&caller)
        .into_iter()
        .map(|h| {
            json!({
                "handle": h.id,
                "env_id": h.env_id,
                "num_envs": h.num_envs,
                "idle_ms": h.idle.as_millis() as u64,
            })
        })
        .collect();
    app.sized(json!({ "handles": handles }))
}

impl App {
    /// The runs folder, for a caller with a valid token (when auth is on).
    fn runs(&self, headers: &HeaderMap) -> Result<Arc<RunsDir>, ApiError> {
        self.caller(headers)?;
        self.runs.clone().ok_or_else(|| {
            ApiError::new(
                Code::NotFound,
                "this server serves no training runs: start it with --runs-dir DIR",
            )
        })
    }
}

/// `GET /v1/runs`: `{"runs": [{"name", "bytes"}], "truncated"}`, the subfolders of
/// `--runs-dir` that hold a metrics.jsonl, by name.
async fn list_runs(State(app): State<App>, headers: HeaderMap) -> HttpResult<Response> {
    let runs = app.runs(&headers)?;
    let listing = tokio::task::spawn_blocking(move || runs.list())
        .await
        .map_err(|e| ApiError::new(Code::Internal, format!("listing runs: {e}")))??;
    app.sized(listing)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MetricsQuery {
    /// The first line wanted, counting from 0.
    #[serde(default)]
    from: usize,
    /// At most this many lines (and at most [`MAX_LINES_PER_REPLY`]).
    #[serde(default)]
    max_lines: Option<usize>,
}

/// `GET /v1/runs/{name}/metrics?from=LINE`: the run's complete metrics.jsonl lines from `LINE`
/// on, as `{"from", "lines": [...], "next", "more"}`; ask again from `next` for what follows.
async fn run_metrics(
    State(app): State<App>,
    Path(name): Path<String>,
    headers: HeaderMap,
    query: Result<Query<MetricsQuery>, axum::extract::rejection::QueryRejection>,
) -> HttpResult<Response> {
    let Query(q) = query.map_err(|e| ApiError::invalid(format!("bad query: {e}")))?;
    let runs = app.runs(&headers)?;
    let max_lines = q
        .max_lines
        .unwrap_or(MAX_LINES_PER_REPLY)
        .clamp(1, MAX_LINES_PER_REPLY);
    // Room for the reply's own fields and the JSON re-encoding of the lines' numbers.
    let max_bytes = (app.hub.limits().max_message_bytes / 2).min(MAX_BYTES_PER_REPLY);
    let page =
        tokio::task::spawn_blocking(move || runs.metrics(&name, q.from, max_lines, max_bytes))
            .await
            .map_err(|e| ApiError::new(Code::Internal, format!("reading metrics: {e}")))??;
    app.sized(json!({"from": page.from, "lines": page.lines, "next": page.next, "more": page.more}))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MakeBody {
    env_id: String,
    #[serde(default)]
    config: Option<Value>,
    #[serde(default)]
    num_envs: Option<u32>,
    #[serde(default)]
    seed: Option<u64>,
}

async fn make(State(app): State<App>, headers: HeaderMap, body: Body) -> HttpResult<Json<Value>> {
    let b: MakeBody = app.body(&headers, body).await?;
    let call = Call::Make(pb::MakeRequest {
        env_id: b.env_id,
        config_json: b.config.map(|c| c.to_string()).unwrap_or_default(),
        num_envs: b.num_envs.unwrap_or(1),
        seed: b.seed,
    });
    let Reply::Make(r) = app.call(&headers, call).await? else {
        return Err(unexpected().into());
    };
    Ok(Json(
        json!({"handle": r.handle, "num_envs": r.num_envs, "spec": r.spec.as_ref().map(spec_json)}),
    ))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ResetBody {
    #[serde(default)]
    seed: Option<u64>,
}

async fn reset(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Response> {
    let b: ResetBody = app.body(&headers, body).await?;
    let (spec, n) = app.hub.spec_of(&app.caller(&headers)?, &handle)?;
    app.fits(json_step_bound(&spec, n), "Reset")?;
    let Reply::Reset(r) = app
        .call(
            &headers,
            Call::Reset(pb::ResetRequest {
                handle,
                seed: b.seed,
            }),
        )
        .await?
    else {
        return Err(unexpected().into());
    };
    app.sized(json!({"observations": rows_json(&r.observations)?, "infos": infos_json(&r.infos, &spec.info_keys)?}))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StepBody {
    actions: Value,
}

async fn step(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Response> {
    let b: StepBody = app.body(&headers, body).await?;
    let (spec, n) = app.hub.spec_of(&app.caller(&headers)?, &handle)?;
    app.fits(json_step_bound(&spec, n), "Step")?;
    let actions = actions_tensor(&b.actions, spec.action_dim as usize, "actions")?;
    let Reply::Step(r) = app
        .call(
            &headers,
            Call::Step(pb::StepRequest {
                handle,
                actions: Some(actions),
            }),
        )
        .await?
    else {
        return Err(unexpected().into());
    };
    app.sized(json!({
        "observations": rows_json(&r.observations)?,
        "rewards": rows_json(&r.rewards)?,
        "costs": rows_json(&r.costs)?,
        "terminated": r.terminated,
        "truncated": r.truncated,
        "infos": infos_json(&r.infos, &spec.info_keys)?,
        "final_indices": r.final_indices,
        "final_observations": rows_json(&r.final_observations)?,
        "final_infos": infos_json(&r.final_infos, &spec.info_keys)?,
    }))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CostBody {
    #[serde(default)]
    index: u32,
    actions: Value,
    /// Base64 snapshots, one per candidate action.
    #[serde(default)]
    snapshots: Vec<String>,
}

async fn cost(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Response> {
    let b: CostBody = app.body(&headers, body).await?;
    let (spec, _) = app.hub.spec_of(&app.caller(&headers)?, &handle)?;
    let candidates = actions_tensor(&b.actions, spec.action_dim as usize, "actions")?;
    let snapshots = b
        .snapshots
        .iter()
        .map(|s| decode_base64(s))
        .collect::<Result<Vec<_>, _>>()?;
    let call = Call::Cost(pb::CostRequest {
        handle,
        index: b.index,
        candidate_actions: Some(candidates),
        snapshots,
    });
    let Reply::Cost(r) = app.call(&headers, call).await? else {
        return Err(unexpected().into());
    };
    app.sized(
        json!({"costs": rows_json(&r.costs)?, "infos": infos_json(&r.infos, &spec.info_keys)?}),
    )
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RolloutBody {
    /// The instances rolled out from (live states), one plan each; empty with no snapshots:
    /// instance 0.
    #[serde(default)]
    indices: Vec<u32>,
    /// Or base64 snapshots, one plan each.
    #[serde(default)]
    snapshots: Vec<String>,
    candidates: u32,
    horizon: u32,
    /// A backup policy's index (see the spec's `backup_policies`): `actions` then holds each
    /// candidate's first action only.
    #[serde(default)]
    backup: Option<u32>,
    /// With `backup`: also the backup's own rollout, as one more candidate per plan.
    #[serde(default)]
    include_backup: bool,
    /// Action rows, plan-major, then candidate, then step: plans × candidates × horizon rows
    /// (plans × candidates with a backup).
    actions: Value,
}

/// `POST /v1/envs/{handle}/rollout`: the gRPC Rollout, answered as
/// `{"plans": [{"candidates": [{"length", "actions", "rewards", "costs", "infos",
/// "terminated", "truncated"}]}]}` with each candidate's steps up to its length.
async fn rollout(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Response> {
    let b: RolloutBody = app.body(&headers, body).await?;
    let (spec, _) = app.hub.spec_of(&app.caller(&headers)?, &handle)?;
    let mut actions = actions_tensor(&b.actions, spec.action_dim as usize, "actions")?;
    // The hub checks the row count against plans × candidates (× horizon).
    actions.shape = vec![actions.shape.iter().product()];
    let snapshots = b
        .snapshots
        .iter()
        .map(|s| decode_base64(s))
        .collect::<Result<Vec<_>, _>>()?;
    let call = Call::Rollout(pb::RolloutRequest {
        handle,
        indices: b.indices,
        snapshots,
        candidates: b.candidates,
        horizon: b.horizon,
        backup: b.backup,
        actions: Some(actions),
        include_backup: b.include_backup,
    });
    let Reply::Rollout(r) = app.call(&headers, call).await? else {
        return Err(unexpected().into());
    };
    let decode = |t: &Option<pb::Tensor>| {
        t.as_ref()
            .ok_or_else(|| ApiError::new(Code::Internal, "missing tensor"))
            .and_then(|t| tensor::decode(t).map_err(|e| ApiError::new(Code::Internal, e)))
    };
    let (actions, rewards, costs, infos) = (
        decode(&r.actions)?,
        decode(&r.rewards)?,
        decode(&r.costs)?,
        decode(&r.infos)?,
    );
    let h = b.horizon as usize;
    let (a, c) = (spec.action_dim as usize, spec.cost_channels.len());
    let keys = &spec.info_keys;
    let k = keys.len();
    let rows = |v: &[f32], w: usize, from: usize, len: usize| -> Value {
        (from..from + len)
            .map(|r| Value::Array(v[r * w..(r + 1) * w].iter().map(|&x| number(x)).collect()))
            .collect()
    };
    let per_plan = b.candidates as usize + usize::from(b.include_backup);
    let plans: Vec<Value> = r
        .lengths
        .chunks(per_plan.max(1))
        .enumerate()
        .map(|(p, lengths)| {
            let candidates: Vec<Value> = lengths
                .iter()
                .enumerate()
                .map(|(j, &len)| {
                    let (from, len) = ((p * per_plan + j) * h, len as usize);
                    let infos: Vec<Value> = (from..from + len)
                        .map(|r| {
                            Value::Object(
                                keys.iter()
                                    .cloned()
                                    .zip(infos[r * k..(r + 1) * k].iter().map(|&x| number(x)))
                                    .collect::<Map<_, _>>(),
                            )
                        })
                        .collect();
                    json!({
                        "length": len,
                        "actions": rows(&actions, a, from, len),
                        "rewards": rewards[from..from + len].iter().map(|&x| number(x)).collect::<Vec<_>>(),
                        "costs": rows(&costs, c, from, len),
                        "infos": infos,
                        "terminated": r.terminated[from..from + len],
                        "truncated": r.truncated[from..from + len],
                    })
                })
                .collect();
            json!({"candidates": candidates})
        })
        .collect();
    app.sized(json!({ "plans": plans }))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ComputeRewardBody {
    /// N achieved goals: N rows of goal_dim numbers, or N·goal_dim numbers flat.
    achieved: Value,
    /// N desired goals, shaped like `achieved`.
    desired: Value,
}

/// `POST /v1/envs/{handle}/compute_reward`: the gRPC ComputeReward, `{"achieved": [[…], …],
/// "desired": [[…], …]}` answered as `{"rewards": [r₀, …]}`, one per goal pair.
async fn compute_reward(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Response> {
    let b: ComputeRewardBody = app.body(&headers, body).await?;
    let call = Call::ComputeReward(pb::ComputeRewardRequest {
        handle,
        achieved: Some(goals_tensor(&b.achieved, "achieved")?),
        desired: Some(goals_tensor(&b.desired, "desired")?),
    });
    let Reply::ComputeReward(r) = app.call(&headers, call).await? else {
        return Err(unexpected().into());
    };
    app.sized(json!({"rewards": rows_json(&r.rewards)?}))
}

/// Goals as a tensor: rows of numbers (`[N, d]`, every row of one length) or one flat array
/// (`[N·d]`); the hub checks the sizes against the env's goal_dim.
fn goals_tensor(v: &Value, what: &str) -> Result<pb::Tensor, ApiError> {
    let rows = v
        .as_array()
        .ok_or_else(|| ApiError::invalid(format!("{what} must be an array of goals")))?;
    let number = |x: &Value, at: String| {
        x.as_f64()
            .map(|x| x as f32)
            .ok_or_else(|| ApiError::invalid(format!("{what}{at} holds {x}, not a number")))
    };
    if rows.iter().all(|r| !r.is_array()) {
        let flat = rows
            .iter()
            .enumerate()
            .map(|(i, x)| number(x, format!("[{i}]")))
            .collect::<Result<Vec<f32>, _>>()?;
        return Ok(tensor::encode(&[flat.len()], &flat));
    }
    let width = rows[0].as_array().map_or(0, Vec::len);
    let mut flat = Vec::with_capacity(rows.len() * width);
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .ok_or_else(|| ApiError::invalid(format!("{what}[{i}] is not a row of numbers")))?;
        if row.len() != width {
            return Err(ApiError::invalid(format!(
                "{what}[{i}] has {} values, {what}[0] has {width}",
                row.len()
            )));
        }
        for (j, x) in row.iter().enumerate() {
            flat.push(number(x, format!("[{i}][{j}]"))?);
        }
    }
    Ok(tensor::encode(&[rows.len(), width], &flat))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SnapshotBody {
    #[serde(default)]
    index: u32,
}

async fn snapshot(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Response> {
    let b: SnapshotBody = app.body(&headers, body).await?;
    let Reply::Snapshot(r) = app
        .call(
            &headers,
            Call::Snapshot(pb::SnapshotRequest {
                handle,
                index: b.index,
            }),
        )
        .await?
    else {
        return Err(unexpected().into());
    };
    app.sized(json!({"snapshot": base64::engine::general_purpose::STANDARD.encode(&r.snapshot)}))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RestoreBody {
    #[serde(default)]
    index: u32,
    snapshot: String,
}

async fn restore(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> HttpResult<Json<Value>> {
    let b: RestoreBody = app.body(&headers, body).await?;
    let snapshot = decode_base64(&b.snapshot)?;
    let Reply::Restore(_) = app
        .call(
            &headers,
            Call::Restore(pb::RestoreRequest {
                handle,
                index: b.index,
                snapshot,
            }),
        )
        .await?
    else {
        return Err(unexpected().into());
    };
    Ok(Json(json!({})))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RenderQuery {
    #[serde(default)]
    index: u32,
    #[serde(default)]
    width: u32,
    #[serde(default)]
    height: u32,
}

async fn render(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
    query: Result<Query<RenderQuery>, axum::extract::rejection::QueryRejection>,
) -> HttpResult<Response> {
    let Query(q) = query.map_err(|e| ApiError::invalid(format!("bad query: {e}")))?;
    let call = Call::Render(pb::RenderRequest {
        handle,
        index: q.index,
        width: q.width,
        height: q.height,
    });
    let Reply::Render(r) = app.call(&headers, call).await? else {
        return Err(unexpected().into());
    };
    // A frame shows the handle's state now: never answer a later request from a cache.
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        r.png,
    )
        .into_response())
}

async fn close(
    State(app): State<App>,
    Path(handle): Path<String>,
    headers: HeaderMap,
) -> HttpResult<Json<Value>> {
    let Reply::Close(_) = app
        .call(&headers, Call::Close(pb::CloseRequest { handle }))
        .await?
    else {
        return Err(unexpected().into());
    };
    Ok(Json(json!({})))
}

fn decode_base64(s: &str) -> Result<bytes::Bytes, ApiError> {
    base64::engine::general_purpose::STANDARD
        .decode(s)
        .map(bytes::Bytes::from)
        .map_err(|e| ApiError::invalid(format!("snapshot is not base64: {e}")))
}

fn number(v: f32) -> Value {
    // The shortest decimal that reads back as this f32 (4.02, not 4.019999980926514), so
    // parsing it as a double and rounding to float32 recovers the exact value. JSON has no ∞ or
    // NaN: they travel as null.
    let shortest: f64 = v.to_string().parse().unwrap_or(f64::NAN);
    serde_json::Number::from_f64(shortest)
        .map(Value::Number)
        .unwrap_or(Value::Null)
}

/// A tensor as JSON: `[n]` as a flat array, `[n, d]` as n arrays of d.
fn rows_json(t: &Option<pb::Tensor>) -> Result<Value, ApiError> {
    let t = t
        .as_ref()
        .ok_or_else(|| ApiError::new(Code::Internal, "missing tensor"))?;
    let values = tensor::decode(t).map_err(|e| ApiError::new(Code::Internal, e))?;
    Ok(match t.shape.as_slice() {
        [_, d] if *d > 0 => Value::Array(
            values
                .chunks_exact(*d as usize)
                .map(|row| Value::Array(row.iter().map(|&v| number(v)).collect()))
                .collect(),
        ),
        [n, 0] => Value::Array(vec![Value::Array(vec![]); *n as usize]),
        _ => Value::Array(values.iter().map(|&v| number(v)).collect()),
    })
}

/// An info tensor as one `{key: value}` object per row.
fn infos_json(t: &Option<pb::Tensor>, keys: &[String]) -> Result<Value, ApiError> {
    let Value::Array(rows) = rows_json(t)? else {
        return Ok(Value::Null);
    };
    Ok(Value::Array(
        rows.into_iter()
            .map(|row| match row {
                Value::Array(values) => {
                    Value::Object(keys.iter().cloned().zip(values).collect::<Map<_, _>>())
                }
                other => other,
            })
            .collect(),
    ))
}

/// `[[a, …], …]` (one row per instance or candidate) or a flat `[a, …]` when rows have one
/// element, as a `[rows, action_dim]` tensor.
fn actions_tensor(v: &Value, action_dim: usize, what: &str) -> Result<pb::Tensor, ApiError> {
    let rows = v
        .as_array()
        .ok_or_else(|| ApiError::invalid(format!("{what} must be an array of rows")))?;
    let mut flat = Vec::with_capacity(rows.len() * action_dim);
    for (i, row) in rows.iter().enumerate() {
        let values: Vec<&Value> = match row {
            Value::Array(r) => r.iter().collect(),
            scalar => vec![scalar],
        };
        if values.len() != action_dim {
            return Err(ApiError::invalid(format!(
                "{what}[{i}] has {} values, the action space has {action_dim}",
                values.len()
            )));
        }
        for x in values {
            let x = x
                .as_f64()
                .ok_or_else(|| ApiError::invalid(format!("{what}[{i}] holds {x}, not a number")))?;
            flat.push(x as f32);
        }
    }
    Ok(tensor::encode(&[rows.len(), action_dim], &flat))
}

fn space_json(s: &pb::Space) -> Value {
    use pb::space::Kind;
    let boxed = |b: &pb::BoxSpace| json!({"shape": b.shape, "low": b.low.iter().map(|&v| number(v)).collect::<Vec<_>>(), "high": b.high.iter().map(|&v| number(v)).collect::<Vec<_>>()});
    match &s.kind {
        Some(Kind::Box(b)) => json!({"box": boxed(b)}),
        Some(Kind::Discrete(n)) => json!({"discrete": n}),
        Some(Kind::Dict(d)) => {
            json!({"dict": d.parts.iter().map(|p| json!({"name": p.name, "space": p.space.as_ref().map(boxed)})).collect::<Vec<_>>()})
        }
        None => Value::Null,
    }
}

fn spec_json(s: &pb::EnvSpec) -> Value {
    json!({
        "env_id": s.env_id,
        "observation_space": s.observation_space.as_ref().map(space_json),
        "action_space": s.action_space.as_ref().map(space_json),
        "cost_channels": s.cost_channels,
        "info_keys": s.info_keys,
        "reward_range": [number(s.reward_min), number(s.reward_max)],
        "max_episode_steps": s.max_episode_steps,
        "obs_dim": s.obs_dim,
        "action_dim": s.action_dim,
        "backup_policies": s.backup_policies,
        "task_metrics": s.task_metrics.iter().map(|m| json!({"info_key": m.info_key, "rate": m.rate})).collect::<Vec<_>>(),
    })
}
