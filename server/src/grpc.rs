//! The gRPC transport: `hardline.v1.EnvService` over tonic, a thin shell around [`Hub::dispatch`].

use std::collections::HashMap;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use hardline_proto::v1 as pb;
use pb::env_service_server::EnvService;
use pb::session_request::Call;
use pb::session_response::Result as Reply;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::auth::{Auth, Caller};
use crate::error::ApiError;
use crate::hub::{call_handle, is_handle_id, Hub};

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
        let timeout = client_timeout(&request);
        let reply = self
            .hub
            .dispatch(&caller, wrap(request.into_inner()), timeout)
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
    async fn rollout(
        &self,
        r: Request<pb::RolloutRequest>,
    ) -> Result<Response<pb::RolloutResponse>, Status> {
        self.unary(r, Call::Rollout, |reply| {
            if let Reply::Rollout(x) = reply {
                Some(x)
            } else {
                None
            }
        })
        .await
    }
    async fn compute_reward(
        &self,
        r: Request<pb::ComputeRewardRequest>,
    ) -> Result<Response<pb::ComputeRewardResponse>, Status> {
        self.unary(r, Call::ComputeReward, |reply| {
            if let Reply::ComputeReward(x) = reply {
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
        // Requests queued on lanes hold their bytes until dispatched: at most this many, so a
        // client cannot park 256 lanes × 1,024 large messages in the server's memory.
        let queued_cap = SESSION_QUEUED_BYTES
            .max(2 * hub.limits().max_message_bytes)
            .min(u32::MAX as usize);
        let queued = Arc::new(tokio::sync::Semaphore::new(queued_cap));
        tokio::spawn(async move {
            let mut lanes: HashMap<String, Lane> = HashMap::new();
            while let Some(message) = incoming.next().await {
                let r = match message {
                    Ok(r) => r,
                    // A broken request stream (e.g. an oversized or undecodable message) ends
                    // the session with its status, in the protocol's codes.
                    Err(status) => {
                        let _ = tx.send(Err(protocol_status(status))).await;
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
                // Only well-formed handle ids get a lane (and a key in `lanes`): anything else is
                // answered NOT_FOUND at once, and never kept.
                let lane = match call_handle(&call) {
                    Some(handle)
                        if is_handle_id(handle)
                            && (lanes.contains_key(handle) || lanes.len() < MAX_LANES) =>
                    {
                        Some(
                            lanes
                                .entry(handle.to_string())
                                .or_insert_with(|| lane(hub.clone(), caller.clone(), tx.clone())),
                        )
                    }
                    _ => None,
                };
                let sent = match lane {
                    Some(lane) => {
                        let bytes = call.encoded_len().clamp(1, queued_cap) as u32;
                        let Ok(permit) = queued.clone().acquire_many_owned(bytes).await else {
                            break;
                        };
                        lane.send((r.request_id, call, permit)).await.is_ok()
                    }
                    None => tx
                        .send(Ok(answer(
                            r.request_id,
                            hub.dispatch(&caller, call, None).await,
                        )))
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

type Lane = tokio::sync::mpsc::Sender<(u64, Call, tokio::sync::OwnedSemaphorePermit)>;
type Replies = tokio::sync::mpsc::Sender<Result<pb::SessionResponse, Status>>;

/// Distinct handles one Session runs in parallel; calls on further handles run inline.
const MAX_LANES: usize = 256;

/// Request bytes one Session may have queued on its lanes (or twice the message limit, if more).
const SESSION_QUEUED_BYTES: usize = 64 << 20;

/// Calls queued on one lane run one after another, in order.
fn lane(hub: Arc<Hub>, caller: Caller, replies: Replies) -> Lane {
    let (tx, mut rx) = tokio::sync::mpsc::channel(SESSION_BUFFER);
    tokio::spawn(async move {
        while let Some((request_id, call, permit)) = rx.recv().await {
            let result = hub.dispatch(&caller, call, None).await;
            drop::<tokio::sync::OwnedSemaphorePermit>(permit);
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

/// The deadline a gRPC client sent (`grpc-timeout`: up to 8 digits and a unit, H M S m u n).
fn client_timeout<T>(request: &Request<T>) -> Option<Duration> {
    parse_grpc_timeout(request.metadata().get("grpc-timeout")?.to_str().ok()?)
}

fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// tonic's INTERNAL statuses whose fault is the request's bytes, not the server: a message
/// that does not decode, a body without a message or cut short inside its frame, a frame
/// flagged compressed without `grpc-encoding` or with a flag that is neither 0 nor 1. The wire
/// fuzz (tests/wire_fuzz.rs, `malformed_grpc_frames_get_documented_codes`) found all but the
/// first answered INTERNAL.
const CLIENT_FAULTS: &[&str] = &[
    "failed to decode Protobuf message",
    "Missing request message",
    "Unexpected EOF decoding stream",
    "received message with compressed-flag but no grpc-encoding",
    "received message with invalid compression flag",
];

/// tonic's codec statuses in the protocol's codes: a message over the size limit is
/// RESOURCE_EXHAUSTED (tonic says OUT_OF_RANGE), an undecodable message INVALID_ARGUMENT (tonic
/// says INTERNAL: but the fault is the client's bytes, not the server).
fn protocol_code(code: tonic::Code, message: &str) -> tonic::Code {
    match code {
        tonic::Code::OutOfRange
            if message.contains("message length too large")
                || message.contains("message%20length%20too%20large") =>
        {
            tonic::Code::ResourceExhausted
        }
        tonic::Code::Internal
            if CLIENT_FAULTS.iter().any(|fault| {
                message.contains(fault) || message.contains(&fault.replace(' ', "%20"))
            }) =>
        {
            tonic::Code::InvalidArgument
        }
        other => other,
    }
}

fn protocol_status(status: Status) -> Status {
    let code = protocol_code(status.code(), status.message());
    if code == status.code() {
        status
    } else {
        Status::new(code, status.message().to_string())
    }
}

/// `protocol_code` where the status travels in the response headers (a trailers-only
/// response, which is how tonic answers a unary request it could not decode).
pub fn message_limit_status<B>(mut response: axum::http::Response<B>) -> axum::http::Response<B> {
    let headers = response.headers_mut();
    let code = headers
        .get("grpc-status")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<i32>().ok())
        .map(tonic::Code::from_i32);
    let message = headers
        .get("grpc-message")
        .and_then(|m| m.to_str().ok())
        .unwrap_or("");
    if let Some(code) = code {
        let mapped = protocol_code(code, message);
        if mapped != code {
            let value = axum::http::HeaderValue::from_str(&(mapped as i32).to_string())
                .expect("a number is a header value");
            headers.insert("grpc-status", value);
        }
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeouts_parse_as_the_spec_writes_them() {
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("3S"), Some(Duration::from_secs(3)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(
            parse_grpc_timeout("99999999u"),
            Some(Duration::from_micros(99_999_999))
        );
        assert_eq!(parse_grpc_timeout("1000000000m"), None, "at most 8 digits");
        assert_eq!(parse_grpc_timeout("5x"), None);
        assert_eq!(parse_grpc_timeout("m"), None);
    }

    #[test]
    fn codec_statuses_take_the_protocol_codes() {
        let decode = Status::internal("failed to decode Protobuf message: invalid wire type");
        assert_eq!(protocol_status(decode).code(), tonic::Code::InvalidArgument);
        let big = Status::out_of_range(
            "Error, decoded message length too large: found 9 bytes, the limit is: 4 bytes",
        );
        assert_eq!(protocol_status(big).code(), tonic::Code::ResourceExhausted);
        for m in [
            "Missing request message.",
            "Unexpected%20EOF%20decoding%20stream.",
            "protocol error: received message with compressed-flag but no grpc-encoding was specified",
            "protocol error: received message with invalid compression flag: 7 (valid flags are 0 and 1), while sending request",
        ] {
            assert_eq!(
                protocol_status(Status::internal(m)).code(),
                tonic::Code::InvalidArgument,
                "{m}"
            );
        }
        let other = Status::internal("something else");
        assert_eq!(protocol_status(other).code(), tonic::Code::Internal);
    }
}
