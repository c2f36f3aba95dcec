//! The gRPC transport: `hardline.v1.EnvService` over tonic, a thin shell around [`Hub::dispatch`].

use std::collections::HashMap;
use std::pin::Pin;
use std::sync::Arc;

use hardline_proto::v1 as pb;
use pb::env_service_server::EnvService;
use pb::session_request::Call;
use pb::session_response::Result as Reply;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::auth::{Auth, Caller};
use crate::error::ApiError;
use crate::hub::{call_handle, Hub};

pub struct GrpcService {
    pub hub: Arc<Hub>,
    pub auth: Arc<Auth>,
}

impl GrpcService {
    fn caller<T>(&self, request: &Request<T>) -> Result<Caller, Status> {
        let header = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok());
        Ok(self.auth.authenticate(header)?)
    }

    /// One unary call: authenticate, wrap into the hub's `Call`, unwrap the matching reply.
    async fn unary<Q, A>(
        &self,
        request: Request<Q>,
        wrap: fn(Q) -> Call,
        unwrap: fn(Reply) -> Option<A>,
    ) -> Result<Response<A>, Status> {
        let caller = self.caller(&request)?;
        let reply = self
            .hub
            .dispatch(&caller, wrap(request.into_inner()))
            .await?;
        unwrap(reply)
            .map(Response::new)
            .ok_or_else(|| Status::internal("dispatch answered another call"))
    }
}

/// Requests a Session stream may have waiting for the client to read their responses.
const SESSION_BUFFER: usize = 1024;

#[tonic::async_trait]
impl EnvService for GrpcService {
    async fn server_info(
        &self,
        r: Request<pb::ServerInfoRequest>,
    ) -> Result<Response<pb::ServerInfoResponse>, Status> {
        self.unary(r, Call::ServerInfo, |reply| {
            if let Reply::ServerInfo(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn list_envs(
        &self,
        r: Request<pb::ListEnvsRequest>,
    ) -> Result<Response<pb::ListEnvsResponse>, Status> {
        self.unary(r, Call::ListEnvs, |reply| {
            if let Reply::ListEnvs(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn make(
        &self,
        r: Request<pb::MakeRequest>,
    ) -> Result<Response<pb::MakeResponse>, Status> {
        self.unary(r, Call::Make, |reply| {
            if let Reply::Make(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn reset(
        &self,
        r: Request<pb::ResetRequest>,
    ) -> Result<Response<pb::ResetResponse>, Status> {
        self.unary(r, Call::Reset, |reply| {
            if let Reply::Reset(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn step(
        &self,
        r: Request<pb::StepRequest>,
    ) -> Result<Response<pb::StepResponse>, Status> {
        self.unary(r, Call::Step, |reply| {
            if let Reply::Step(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn cost(
        &self,
        r: Request<pb::CostRequest>,
    ) -> Result<Response<pb::CostResponse>, Status> {
        self.unary(r, Call::Cost, |reply| {
            if let Reply::Cost(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn snapshot(
        &self,
        r: Request<pb::SnapshotRequest>,
    ) -> Result<Response<pb::SnapshotResponse>, Status> {
        self.unary(r, Call::Snapshot, |reply| {
            if let Reply::Snapshot(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn restore(
        &self,
        r: Request<pb::RestoreRequest>,
    ) -> Result<Response<pb::RestoreResponse>, Status> {
        self.unary(r, Call::Restore, |reply| {
            if let Reply::Restore(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn render(
        &self,
        r: Request<pb::RenderRequest>,
    ) -> Result<Response<pb::RenderResponse>, Status> {
        self.unary(r, Call::Render, |reply| {
            if let Reply::Render(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn close(
        &self,
        r: Request<pb::CloseRequest>,
    ) -> Result<Response<pb::CloseResponse>, Status> {
        self.unary(r, Call::Close, |reply| {
            if let Reply::Close(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }

    type SessionStream =
        Pin<Box<dyn Stream<Item = Result<pb::SessionResponse, Status>> + Send + 'static>>;

    /// Calls on one handle run in arrival order, one at a time (a lane per handle); calls on
    /// different handles run in parallel, so their answers may overtake each other. Calls
    /// without a handle (ServerInfo, ListEnvs, Make) run before the next request is read.
    async fn session(
        &self,
        request: Request<Streaming<pb::SessionRequest>>,
    ) -> Result<Response<Self::SessionStream>, Status> {
        let caller = self.caller(&request)?;
        let mut incoming = request.into_inner();
        let hub = self.hub.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(SESSION_BUFFER);
        tokio::spawn(async move {
            let mut lanes: HashMap<String, Lane> = HashMap::new();
            while let Some(message) = incoming.next().await {
                let r = match message {
                    Ok(r) => r,
                    // A broken request stream (e.g. an oversized message) ends the session
                    // with its status.
                    Err(status) => {
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                };
                let Some(call) = r.call else {
                    let e = ApiError::invalid("a SessionRequest needs a call");
                    if tx.send(Ok(answer(r.request_id, Err(e)))).await.is_err() {
                        break;
                    }
                    continue;
                };
                let lane = match call_handle(&call) {
                    Some(handle) if lanes.contains_key(handle) || lanes.len() < MAX_LANES => Some(
                        lanes
                            .entry(handle.to_string())
                            .or_insert_with(|| lane(hub.clone(), caller.clone(), tx.clone())),
                    ),
                    _ => None,
                };
                let sent = match lane {
                    Some(lane) => lane.send((r.request_id, call)).await.is_ok(),
                    None => tx
                        .send(Ok(answer(r.request_id, hub.dispatch(&caller, call).await)))
                        .await
                        .is_ok(),
                };
                if !sent {
                    break;
                }
            }
            // Dropping the lanes lets each finish the calls it holds, then stop.
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }
}

type Lane = tokio::sync::mpsc::Sender<(u64, Call)>;
type Replies = tokio::sync::mpsc::Sender<Result<pb::SessionResponse, Status>>;

/// Distinct handles one Session runs in parallel; calls on further handles run inline.
const MAX_LANES: usize = 256;

/// Calls queued on one lane run one after another, in order.
fn lane(hub: Arc<Hub>, caller: Caller, replies: Replies) -> Lane {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(u64, Call)>(SESSION_BUFFER);
    tokio::spawn(async move {
        while let Some((request_id, call)) = rx.recv().await {
            let result = hub.dispatch(&caller, call).await;
            if replies.send(Ok(answer(request_id, result))).await.is_err() {
                break;
            }
        }
    });
    tx
}

fn answer(request_id: u64, result: Result<Reply, ApiError>) -> pb::SessionResponse {
    let result = result.unwrap_or_else(|e| {
        Reply::Error(pb::Error {
            code: e.code.grpc() as i32,
            message: e.message,
        })
    });
    pb::SessionResponse {
        request_id,
        result: Some(result),
    }
}

/// tonic reports a message over the decoding limit as OUT_OF_RANGE; the gRPC spec and our
/// protocol call it RESOURCE_EXHAUSTED. Rewrites that status where it travels in the headers
/// (a trailers-only response, which is how a refused unary request is answered).
pub fn message_limit_status<B>(mut response: axum::http::Response<B>) -> axum::http::Response<B> {
    let headers = response.headers_mut();
    let too_large = headers.get("grpc-status").is_some_and(|v| v == "11")
        && headers
            .get("grpc-message")
            .and_then(|m| m.to_str().ok())
            .is_some_and(|m| {
                m.contains("message%20length%20too%20large")
                    || m.contains("message length too large")
            });
    if too_large {
        headers.insert("grpc-status", axum::http::HeaderValue::from_static("8"));
    }
    response
}
