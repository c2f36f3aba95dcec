//! env-server: many hardline environment instances behind gRPC (tonic) and HTTP JSON (axum).
//!
//! One [`hub::Hub`] owns every handle; [`grpc`] and [`http`] are thin translations of their wire
//! formats into the hub's calls, so both transports share every code path below the wire.

pub mod auth;
pub mod cli;
pub mod conn;
pub mod convert;
pub mod error;
pub mod grpc;
pub mod http;
pub mod hub;
pub mod launch;
mod metrics;
pub mod runs;
pub mod tls;
mod ui;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use hardline_proto::v1::env_service_server::EnvServiceServer;
use tokio::net::TcpListener;

pub use auth::Auth;
pub use conn::ConnLimits;
pub use hub::{Hub, Limits, INSTANCE_BYTES_RANGE};
pub use launch::{LocalServer, ServerProcess};
pub use tls::ServerTls;

/// How long in-flight calls may run on after a shutdown signal, by default.
pub const DEFAULT_SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

/// Everything `serve` needs.
pub struct ServerConfig {
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    pub limits: Limits,
    pub auth: Auth,
    pub connections: ConnLimits,
    /// How long in-flight calls may run on after the shutdown signal before they are cut short.
    pub shutdown_grace: Duration,
    /// After the shutdown signal, how long the server keeps its listeners and connections
    /// while draining (Make refused, health NOT_SERVING) before it tells them GOAWAY: time for
    /// a readiness probe to see NOT_SERVING and the Service's endpoints to drop the pod.
    pub drain_delay: Duration,
    /// With auth on, `/metrics` and gRPC reflection still answer without a token. (Health
    /// checks always do.)
    pub public_introspection: bool,
    /// TLS on both listeners (`None`: plaintext).
    pub tls: Option<ServerTls>,
    /// The training runs `/v1/runs` and the `/ui/runs` viewer may read (`None`: none).
    pub runs: Option<runs::RunsDir>,
}

impl ServerConfig {
    /// Loopback on free ports, default limits, no auth.
    pub fn loopback(limits: Limits, auth: Auth) -> Self {
        Self {
            grpc_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            http_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            limits,
            auth,
            connections: ConnLimits::default(),
            shutdown_grace: DEFAULT_SHUTDOWN_GRACE,
            drain_delay: Duration::ZERO,
            public_introspection: false,
            tls: None,
            runs: None,
        }
    }
}

/// The addresses a running server actually bound (port 0 resolved).
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    pub grpc: SocketAddr,
    pub http: SocketAddr,
}

/// What to warn about before serving on `addr`: off loopback, plaintext (no TLS), and no way
/// to tell callers apart — neither bearer tokens (`auth_enabled`) nor client certificates
/// (`client_certs`, mutual TLS).
pub fn exposure_warnings(
    addr: SocketAddr,
    auth_enabled: bool,
    tls_enabled: bool,
    client_certs: bool,
) -> Vec<String> {
    if addr.ip().is_loopback() {
        return vec![];
    }
    let mut warnings = vec![];
    if !tls_enabled {
        warnings.push(format!(
            "{addr} is not a loopback address and this server has no TLS (no --tls-cert/--tls-key): calls, tokens and data cross the network in plaintext"
        ));
    }
    if !auth_enabled && !client_certs {
        warnings.push(format!(
            "{addr} is not a loopback address and auth is off (no --auth-tokens, no --tls-client-ca): anyone who can reach it can make, step and close handles"
        ));
    }
    warnings
}

/// Binds both listeners, then serves until `shutdown` completes. `on_bound` hears the bound
/// addresses before the first request is accepted. After the signal, in-flight calls get
/// `shutdown_grace`; what is still running then is cut short (and logged), and `serve` returns
/// `Ok`.
pub async fn serve(
    config: ServerConfig,
    on_bound: impl FnOnce(Bound),
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let auth = Arc::new(config.auth);
    let hub = Arc::new(Hub::new(config.limits.clone(), auth.enabled())?);
    let bind = |addr: SocketAddr, flag: &'static str| async move {
        TcpListener::bind(addr).await.map_err(|e| {
            anyhow::anyhow!(
                "cannot listen on {addr} (--{flag}): {e}{}",
                if e.kind() == std::io::ErrorKind::AddrInUse {
                    "; another process serves there: stop it, or pick another port (0: any free one)"
                } else {
                    ""
                }
            )
        })
    };
    let grpc_listener = bind(config.grpc_addr, "grpc-addr").await?;
    let http_listener = bind(config.http_addr, "http-addr").await?;
    let bound = Bound {
        grpc: grpc_listener.local_addr()?,
        http: http_listener.local_addr()?,
    };
    let tls = config.tls.as_ref();
    let client_certs = tls.is_some_and(ServerTls::mutual);
    for addr in [bound.grpc, bound.http] {
        for warning in exposure_warnings(addr, auth.enabled(), tls.is_some(), client_certs) {
            tracing::warn!("{warning}");
        }
    }
    // Built before serving, so an unusable configuration fails here, not per connection.
    let acceptors = tls
        .map(|t| {
            Ok::<_, tls::TlsError>((
                t.acceptor(conn::Protocol::Http2)?,
                t.acceptor(conn::Protocol::Http1)?,
            ))
        })
        .transpose()?;
    let (grpc_tls, http_tls) = acceptors.unzip();
    on_bound(bound);

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<EnvServiceServer<grpc::GrpcService>>()
        .await;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let draining_hub = hub.clone();
    let drain_delay = config.drain_delay;
    tokio::spawn(async move {
        shutdown.await;
        // Drain: no new handle (Make answers UNAVAILABLE), the health service says
        // NOT_SERVING (a readiness probe takes the pod out of its Service); after the drain
        // delay every connection is told GOAWAY and in-flight calls get the grace period.
        draining_hub.drain();
        health_reporter
            .set_not_serving::<EnvServiceServer<grpc::GrpcService>>()
            .await;
        health_reporter
            .set_service_status("", tonic_health::ServingStatus::NotServing)
            .await;
        if !drain_delay.is_zero() {
            tracing::info!(
                drain_delay_ms = drain_delay.as_millis() as u64,
                "draining: refusing new handles, health NOT_SERVING"
            );
            tokio::time::sleep(drain_delay).await;
        }
        let _ = stop_tx.send(true);
    });

    let reaper_hub = hub.clone();
    let period =
        (config.limits.idle_timeout / 4).clamp(Duration::from_millis(50), Duration::from_secs(5));
    let reaper = tokio::spawn(async move {
        let mut tick = tokio::time::interval(period);
        loop {
            tick.tick().await;
            reaper_hub.reclaim_idle();
        }
    });

    let limit = config.limits.max_message_bytes;
    let service = EnvServiceServer::new(grpc::GrpcService {
        hub: hub.clone(),
        auth: auth.clone(),
    })
    .max_decoding_message_size(limit)
    .max_encoding_message_size(limit);
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(hardline_proto::v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    // Reflection describes the service to anyone who asks; with auth on it asks for a token
    // unless the operator chose otherwise.
    let reflection_auth = (!config.public_introspection).then(|| auth.clone());
    let reflection = tonic::service::interceptor::InterceptedService::new(
        reflection,
        move |request: tonic::Request<()>| {
            if let Some(auth) = &reflection_auth {
                let header = request
                    .metadata()
                    .get("authorization")
                    .and_then(|v| v.to_str().ok());
                auth.authenticate(header)?;
            }
            Ok(request)
        },
    );
    let grpc_routes = tonic::service::Routes::new(health_service)
        .add_service(reflection)
        .add_service(service)
        .prepare()
        .into_axum_router();
    let grpc_service = tower::ServiceBuilder::new()
        .layer(tower::util::MapResponseLayer::new(
            grpc::message_limit_status,
        ))
        .service(grpc_routes);
    let http_service = http::router(hub.clone(), auth, config.public_introspection, config.runs);

    let grace = config.shutdown_grace;
    let grpc = conn::serve(
        grpc_listener,
        conn::Protocol::Http2,
        grpc_service,
        config.connections.clone(),
        grpc_tls,
        stop_rx.clone(),
        grace,
    );
    let http = conn::serve(
        http_listener,
        conn::Protocol::Http1,
        http_service,
        config.connections,
        http_tls,
        stop_rx.clone(),
        grace,
    );
    let servers = async { tokio::join!(grpc, http) };
    tokio::pin!(servers);
    let mut stop = stop_rx;
    let mut ended = tokio::select! {
        cut = &mut servers => Some(cut),
        _ = stop.wait_for(|&s| s) => None,
    };
    if ended.is_none() {
        tracing::info!(
            grace_ms = grace.as_millis() as u64,
            "shutdown signal: finishing in-flight calls"
        );
        // Just before the listeners drop what is left, note what that is.
        ended = tokio::select! {
            cut = &mut servers => Some(cut),
            _ = tokio::time::sleep(grace.saturating_sub(Duration::from_millis(5))) => None,
        };
    }
    let (calls, env_work) = hub.in_flight();
    let (cut_grpc, cut_http) = match ended {
        Some(cut) => cut,
        None => servers.await,
    };
    reaper.abort();
    let calls = if cut_grpc + cut_http > 0 {
        calls
    } else {
        vec![]
    };
    if cut_grpc + cut_http > 0 || env_work > 0 {
        tracing::warn!(
            grace_ms = grace.as_millis() as u64,
            grpc_connections = cut_grpc,
            http_connections = cut_http,
            env_work_running = env_work,
            "grace period over: cut short {} call(s) in flight [{}]",
            calls.len(),
            calls.join(", ")
        );
    }
    tracing::info!("shut down");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serving_off_loopback_warns_about_plaintext_and_missing_auth() {
        let loopback: SocketAddr = "127.0.0.1:50051".parse().unwrap();
        let v6_loopback: SocketAddr = "[::1]:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:50051".parse().unwrap();
        assert!(exposure_warnings(loopback, false, false, false).is_empty());
        assert!(exposure_warnings(v6_loopback, false, false, false).is_empty());
        let open = exposure_warnings(any, false, false, false);
        assert_eq!(open.len(), 2, "{open:?}");
        assert!(open[0].contains("no TLS") && open[1].contains("auth is off"));
        let authed = exposure_warnings(any, true, false, false);
        assert_eq!(authed.len(), 1, "{authed:?}");
        assert!(authed[0].contains("no TLS"));
        let encrypted = exposure_warnings(any, false, true, false);
        assert_eq!(encrypted.len(), 1, "{encrypted:?}");
        assert!(encrypted[0].contains("auth is off"));
        // Client certificates tell callers apart as tokens do.
        assert!(exposure_warnings(any, false, true, true).is_empty());
        assert!(exposure_warnings(any, true, true, false).is_empty());
    }
}
