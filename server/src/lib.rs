//! env-server: many hardline environment instances behind gRPC (tonic) and HTTP JSON (axum).
//!
//! One [`hub::Hub`] owns every handle; [`grpc`] and [`http`] are thin translations of their wire
//! formats into the hub's calls, so both transports share every code path below the wire.

pub mod auth;
pub mod cli;
mod convert;
pub mod error;
pub mod grpc;
pub mod http;
pub mod hub;
pub mod launch;
mod metrics;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use hardline_proto::v1::env_service_server::EnvServiceServer;
use tokio::net::TcpListener;

pub use auth::Auth;
pub use hub::{Hub, Limits};
pub use launch::{LocalServer, ServerProcess};

/// How long in-flight requests may run on after a shutdown signal.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

/// Everything `serve` needs.
pub struct ServerConfig {
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    pub limits: Limits,
    pub auth: Auth,
}

/// The addresses a running server actually bound (port 0 resolved).
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    pub grpc: SocketAddr,
    pub http: SocketAddr,
}

/// Binds both listeners, then serves until `shutdown` completes. `on_bound` hears the bound
/// addresses before the first request is accepted.
pub async fn serve(
    config: ServerConfig,
    on_bound: impl FnOnce(Bound),
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let auth = Arc::new(config.auth);
    let hub = Arc::new(Hub::new(config.limits.clone(), auth.enabled())?);
    let grpc_listener = TcpListener::bind(config.grpc_addr).await?;
    let http_listener = TcpListener::bind(config.http_addr).await?;
    let bound = Bound {
        grpc: grpc_listener.local_addr()?,
        http: http_listener.local_addr()?,
    };
    on_bound(bound);

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        let _ = stop_tx.send(true);
    });
    let stop_rx_grace = stop_rx.clone();
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|&s| s).await;
    };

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
    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<EnvServiceServer<grpc::GrpcService>>()
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(hardline_proto::v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let grpc = tonic::transport::Server::builder()
        .layer(tower::util::MapResponseLayer::new(
            grpc::message_limit_status,
        ))
        .add_service(health_service)
        .add_service(reflection)
        .add_service(service)
        .serve_with_incoming_shutdown(
            // Our own listener (so port 0 can be reported), with Nagle off as tonic does for
            // listeners it binds: without it a reply written in two parts waits ~40 ms for the
            // peer's delayed ACK.
            tonic::transport::server::TcpIncoming::from(grpc_listener).with_nodelay(Some(true)),
            stopped(stop_rx.clone()),
        );

    let app = http::router(hub.clone(), auth);
    let http = axum::serve(http_listener, app).with_graceful_shutdown(stopped(stop_rx));

    // After the signal, in-flight requests get a grace period; open streams and idle client
    // connections would otherwise hold the process forever.
    let grace = {
        let rx = stop_rx_grace;
        async move {
            stopped(rx).await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        }
    };
    let result = tokio::select! {
        (grpc_result, http_result) = async { tokio::join!(grpc, async { http.await }) } => {
            grpc_result.map_err(anyhow::Error::from).and(http_result.map_err(anyhow::Error::from))
        }
        _ = grace => {
            tracing::warn!(grace_ms = SHUTDOWN_GRACE.as_millis() as u64, "grace period over, dropping open connections");
            Ok(())
        }
    };
    reaper.abort();
    tracing::info!("shut down");
    result
}
