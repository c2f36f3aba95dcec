//! The Rust client of env-server.
//!
//! * [`Client`] — async, one method per call of the hardline.v1 protocol, plus [`Session`] for
//!   pipelined requests on one stream.
//! * [`BlockingClient`] — the same calls for synchronous code (owns a small runtime).
//! * [`RemoteVecEnv`] — a handle on the server behind the same [`VecEnv`](hardline_envs::VecEnv) trait in-process
//!   envs implement, so training code cannot tell them apart.
//! * [`http`] — a minimal HTTP/1.1 JSON client for probes, tests and benchmarks.
//! * [`discovery`] — `dns:///host:port` targets: every env-server behind a DNS name.
//! * [`FailoverVecEnv`] — instances spread over servers that survive the loss of some.
//! * [`health`] — `env-health`, the gRPC health probe of the container images.
//!
//! Endpoints are `http://host:port` or, for a server with `--tls-cert`, `https://host:port`;
//! [`ClientTls`] in [`ConnectOptions`] names the CA to trust and a client certificate for
//! mutual TLS. `dns:///host:port` names every server behind a DNS name
//! ([`discovery::resolve_servers`]; [`RemoteVecEnv::make_spread`] spreads instances over them).

mod blocking;
mod coalesce;
mod convert;
pub mod discovery;
pub mod failover;
pub mod health;
pub mod http;
mod remote;
mod tls;

use bytes::Bytes;
use hardline_envs::{EnvError, EnvSpec};
use hardline_proto::tensor;
use hardline_proto::v1 as pb;
use pb::env_service_client::EnvServiceClient;
use pb::session_request::Call;
use pb::session_response::Result as Reply;
use serde_json::Value;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

pub use blocking::{BlockingClient, BlockingRuntime, KEEPER_IDLE};
pub use convert::spec_from_pb;
pub use failover::{FailoverEvent, FailoverOptions, FailoverVecEnv};
pub use remote::RemoteVecEnv;
pub use tls::{ClientIdentity, ClientTls, ConnectOptions};

/// A refused or failed call: the server's status code and message, or a transport failure.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{code:?}: {message}")]
pub struct ClientError {
    pub code: tonic::Code,
    pub message: String,
}

impl ClientError {
    fn new(code: tonic::Code, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

/// `: cause: its cause …` for every error below `e`, which is where a failed connection says
/// why (an unknown issuer, a name that does not match, the server's GOAWAY text); causes that
/// repeat what was already said (wrappers often print their source) are left out.
fn causes(e: &dyn std::error::Error) -> String {
    let mut said = e.to_string();
    let mut detail = String::new();
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !said.contains(&text) {
            detail.push_str(&format!(": {text}"));
            said.push_str(&text);
        }
        source = s.source();
    }
    detail
}

impl From<tonic::Status> for ClientError {
    fn from(s: tonic::Status) -> Self {
        // A status the server sent has no source; one made of a broken connection does.
        Self::new(s.code(), format!("{}{}", s.message(), causes(&s)))
    }
}

impl From<tonic::transport::Error> for ClientError {
    fn from(e: tonic::transport::Error) -> Self {
        Self::new(
            tonic::Code::Unavailable,
            format!("cannot reach the server: {e}{}", causes(&e)),
        )
    }
}

impl From<ClientError> for EnvError {
    fn from(e: ClientError) -> Self {
        EnvError::Remote {
            code: format!("{:?}", e.code),
            message: e.message,
        }
    }
}

/// Adds `authorization: Bearer <token>` to every call when a token is set.
#[derive(Clone)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for BearerToken {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            request.metadata_mut().insert("authorization", v.clone());
        }
        Ok(request)
    }
}

type Inner = EnvServiceClient<InterceptedService<Channel, BearerToken>>;

/// Largest message the client accepts from the server; the server enforces its own limit.
const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// A handle made on the server.
#[derive(Debug, Clone)]
pub struct RemoteHandle {
    pub id: String,
    pub spec: EnvSpec,
    pub num_envs: usize,
}

/// Async client of one env-server.
#[derive(Clone)]
pub struct Client {
    inner: Inner,
}

impl Client {
    /// Connects to `endpoint` (`http://127.0.0.1:50051`, or `https://…` trusting the
    /// platform's roots; a bare `host:port` is plaintext).
    pub async fn connect(endpoint: &str) -> Result<Self, ClientError> {
        Self::connect_with(endpoint, &ConnectOptions::default()).await
    }

    /// Connects and sends `token` as a bearer token with every call.
    pub async fn connect_with_token(
        endpoint: &str,
        token: Option<&str>,
    ) -> Result<Self, ClientError> {
        let options = ConnectOptions {
            token: token.map(str::to_string),
            tls: None,
            timeout: None,
        };
        Self::connect_with(endpoint, &options).await
    }

    /// Connects with a token and TLS settings. With `options.tls` a bare `host:port` is
    /// reached over TLS, and an `http://` endpoint is refused. A `dns:///host:port` endpoint
    /// connects to the first of the name's addresses that answers (gRPC's `pick_first`; a
    /// handle lives on one server, so one client talks to one); to use every server behind a
    /// name, [`discovery::resolve_servers`] lists them.
    pub async fn connect_with(
        endpoint: &str,
        options: &ConnectOptions,
    ) -> Result<Self, ClientError> {
        let channel = channel(endpoint, options).await?;
        let token = match options.token.as_deref() {
            Some(t) => Some(format!("Bearer {t}").parse().map_err(|_| {
                ClientError::new(
                    tonic::Code::InvalidArgument,
                    "token must be printable ASCII",
                )
            })?),
            None => None,
        };
        let inner = EnvServiceClient::with_interceptor(channel, BearerToken(token))
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        Ok(Self { inner })
    }

    pub async fn server_info(&mut self) -> Result<pb::ServerInfoResponse, ClientError> {
        Ok(self
            .inner
            .server_info(pb::ServerInfoRequest {})
            .await?
            .into_inner())
    }

    pub async fn list_envs(&mut self) -> Result<Vec<pb::EnvInfo>, ClientError> {
        Ok(self
            .inner
            .list_envs(pb::ListEnvsRequest {})
            .await?
            .into_inner()
            .envs)
    }

    /// Makes `num_envs` instances of `env_id` with `config` (a JSON object; `{}` for defaults).
    pub async fn make(
        &mut self,
        env_id: &str,
        config: &Value,
        num_envs: usize,
        seed: Option<u64>,
    ) -> Result<RemoteHandle, ClientError> {
        let r = self
            .inner
            .make(make_request(env_id, config, num_envs, seed))
            .await?
            .into_inner();
        handle_from(r)
    }

    pub async fn reset(
        &mut self,
        handle: &str,
        seed: Option<u64>,
    ) -> Result<pb::ResetResponse, ClientError> {
        Ok(self
            .inner
            .reset(pb::ResetRequest {
                handle: handle.into(),
                seed,
            })
            .await?
            .into_inner())
    }

    /// Steps every instance; `actions` holds `rows` rows of the action dimension.
    pub async fn step(
        &mut self,
        handle: &str,
        actions: &[f32],
        rows: usize,
    ) -> Result<pb::StepResponse, ClientError> {
        Ok(self
            .inner
            .step(step_request(handle, actions, rows))
            .await?
            .into_inner())
    }

    /// Scores `rows` candidate actions at the live state of instance `index`, or, with
    /// snapshots (one per candidate), at those states.
    pub async fn cost(
        &mut self,
        handle: &str,
        index: usize,
        candidates: &[f32],
        rows: usize,
        snapshots: Vec<Bytes>,
    ) -> Result<pb::CostResponse, ClientError> {
        let request = pb::CostRequest {
            handle: handle.into(),
            index: index as u32,
            candidate_actions: Some(rows_tensor(candidates, rows)),
            snapshots,
        };
        Ok(self.inner.cost(request).await?.into_inner())
    }

    /// The Rollout call as the protocol states it (see `RolloutRequest` in the .proto);
    /// [`RemoteVecEnv`] wraps it as [`QueryVecEnv::rollout_each`] and `rollout_at`.
    ///
    /// [`QueryVecEnv::rollout_each`]: hardline_envs::QueryVecEnv::rollout_each
    pub async fn rollout(
        &mut self,
        request: pb::RolloutRequest,
    ) -> Result<pb::RolloutResponse, ClientError> {
        Ok(self.inner.rollout(request).await?.into_inner())
    }

    /// The rewards of goal pairs of a goal env (`Env::compute_reward` on the server):
    /// `achieved` and `desired` hold N goals of the env's goal_dim each, sent flat; one reward
    /// per pair comes back. A request over the server's message limit is refused
    /// (RESOURCE_EXHAUSTED): [`RemoteVecEnv`]'s `compute_reward` splits large batches.
    pub async fn compute_reward(
        &mut self,
        handle: &str,
        achieved: &[f32],
        desired: &[f32],
    ) -> Result<Vec<f32>, ClientError> {
        let request = pb::ComputeRewardRequest {
            handle: handle.into(),
            achieved: Some(tensor::encode(&[achieved.len()], achieved)),
            desired: Some(tensor::encode(&[desired.len()], desired)),
        };
        let r = self.inner.compute_reward(request).await?.into_inner();
        let rewards = r.rewards.as_ref().ok_or_else(|| {
            ClientError::new(
                tonic::Code::Internal,
                "ComputeReward answered without rewards",
            )
        })?;
        tensor::decode(rewards).map_err(|e| {
            ClientError::new(
                tonic::Code::Internal,
                format!("malformed ComputeReward rewards: {e}"),
            )
        })
    }

    pub async fn snapshot(&mut self, handle: &str, index: usize) -> Result<Bytes, ClientError> {
        Ok(self
            .inner
            .snapshot(pb::SnapshotRequest {
                handle: handle.into(),
                index: index as u32,
            })
            .await?
            .into_inner()
            .snapshot)
    }

    pub async fn restore(
        &mut self,
        handle: &str,
        index: usize,
        snapshot: Bytes,
    ) -> Result<(), ClientError> {
        self.inner
            .restore(pb::RestoreRequest {
                handle: handle.into(),
                index: index as u32,
                snapshot,
            })
            .await?;
        Ok(())
    }

    /// A PNG of instance `index`.
    pub async fn render(
        &mut self,
        handle: &str,
        index: usize,
        width: u32,
        height: u32,
    ) -> Result<Bytes, ClientError> {
        let r = pb::RenderRequest {
            handle: handle.into(),
            index: index as u32,
            width,
            height,
        };
        Ok(self.inner.render(r).await?.into_inner().png)
    }

    pub async fn close(&mut self, handle: &str) -> Result<(), ClientError> {
        self.inner
            .close(pb::CloseRequest {
                handle: handle.into(),
            })
            .await?;
        Ok(())
    }

    /// Opens a `Session` stream for pipelined requests.
    pub async fn session(&mut self) -> Result<Session, ClientError> {
        let (tx, rx) = tokio::sync::mpsc::channel(1024);
        let responses = self
            .inner
            .session(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await?
            .into_inner();
        Ok(Session {
            tx,
            responses,
            next_id: 0,
        })
    }
}

/// A connected gRPC channel to `endpoint` (as [`Client::connect_with`] takes it), for the
/// client and for other services on the same port (the health probe, `env-health`).
pub async fn channel(endpoint: &str, options: &ConnectOptions) -> Result<Channel, ClientError> {
    let Some(dns) = discovery::parse_dns(endpoint)? else {
        return channel_to(endpoint, options).await;
    };
    let addrs = discovery::resolve_dns(endpoint, &dns, &discovery::SystemResolver)?;
    let name = dns
        .host
        .parse::<std::net::IpAddr>()
        .is_err()
        .then_some(dns.host);
    let mut failures = vec![];
    for addr in addrs {
        let server = discovery::ServerEndpoint {
            endpoint: addr.to_string(),
            server_name: name.clone(),
            target: endpoint.to_string(),
        };
        match channel_to(&server.endpoint, &server.options(options)).await {
            Ok(channel) => return Ok(channel),
            Err(e) => failures.push(format!("{addr}: {}", e.message)),
        }
    }
    Err(ClientError::new(
        tonic::Code::Unavailable,
        format!(
            "no address of `{endpoint}` answered: {}",
            failures.join("; ")
        ),
    ))
}

async fn channel_to(endpoint: &str, options: &ConnectOptions) -> Result<Channel, ClientError> {
    let url = tls::endpoint_url(endpoint, options.tls.as_ref())?;
    let bad_endpoint = |e: &dyn std::fmt::Display| {
        ClientError::new(
            tonic::Code::InvalidArgument,
            format!("bad endpoint `{endpoint}`: {e}"),
        )
    };
    let mut channel = Channel::from_shared(url.clone())
        .map_err(|e| bad_endpoint(&e))?
        .tcp_nodelay(true);
    if let Some(timeout) = options.timeout {
        channel = channel.timeout(timeout).connect_timeout(timeout);
    }
    // An https:// endpoint without settings trusts the platform's roots.
    let settings = match &options.tls {
        Some(settings) => Some(settings.clone()),
        None => url.starts_with("https://").then(ClientTls::default),
    };
    if let Some(settings) = &settings {
        channel = channel
            .tls_config(tls::tonic_config(settings))
            .map_err(|e| bad_endpoint(&e))?;
    }
    Ok(channel.connect_with_connector(coalesce::Connector).await?)
}

pub(crate) fn make_request(
    env_id: &str,
    config: &Value,
    num_envs: usize,
    seed: Option<u64>,
) -> pb::MakeRequest {
    pb::MakeRequest {
        env_id: env_id.into(),
        config_json: config.to_string(),
        num_envs: num_envs as u32,
        seed,
    }
}

pub(crate) fn handle_from(r: pb::MakeResponse) -> Result<RemoteHandle, ClientError> {
    let spec = r
        .spec
        .as_ref()
        .ok_or_else(|| ClientError::new(tonic::Code::Internal, "Make answered without a spec"))?;
    Ok(RemoteHandle {
        id: r.handle,
        spec: spec_from_pb(spec)?,
        num_envs: r.num_envs as usize,
    })
}

/// `values` as a `[rows, values.len() / rows]` tensor.
pub fn rows_tensor(values: &[f32], rows: usize) -> pb::Tensor {
    let cols = values.len().checked_div(rows).unwrap_or(0);
    tensor::encode(&[rows, cols], values)
}

pub(crate) fn step_request(handle: &str, actions: &[f32], rows: usize) -> pb::StepRequest {
    pb::StepRequest {
        handle: handle.into(),
        actions: Some(rows_tensor(actions, rows)),
    }
}

/// Pipelined calls on one `Session` stream: send many requests, then read their responses (they
/// carry the id `send` returned).
pub struct Session {
    tx: tokio::sync::mpsc::Sender<pb::SessionRequest>,
    responses: tonic::Streaming<pb::SessionResponse>,
    next_id: u64,
}

impl Session {
    /// Queues a call without waiting for its answer; returns its request id.
    pub async fn send(&mut self, call: Call) -> Result<u64, ClientError> {
        let request_id = self.next_id;
        self.next_id += 1;
        self.tx
            .send(pb::SessionRequest {
                request_id,
                call: Some(call),
            })
            .await
            .map_err(|_| {
                ClientError::new(tonic::Code::Unavailable, "the session stream has closed")
            })?;
        Ok(request_id)
    }

    /// The next response: its request id and the call's reply or error.
    pub async fn recv(&mut self) -> Result<(u64, Result<Reply, ClientError>), ClientError> {
        let r = self.responses.message().await?.ok_or_else(|| {
            ClientError::new(tonic::Code::Unavailable, "the server ended the session")
        })?;
        let reply = match r.result {
            Some(Reply::Error(e)) => {
                Err(ClientError::new(tonic::Code::from_i32(e.code), e.message))
            }
            Some(reply) => Ok(reply),
            None => Err(ClientError::new(
                tonic::Code::Internal,
                "empty session response",
            )),
        };
        Ok((r.request_id, reply))
    }
}
