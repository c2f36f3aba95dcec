//! env-server: many hardline environment instances behind gRPC (tonic) and HTTP JSON (axum).
//!
//! One [`hub::Hub`] owns every handle; [`grpc`] and [`http`] are thin translations of their wire
//! formats into the hub's calls, so both transports share every code path below the wire.

pub mod auth;
mod convert;
pub mod error;
pub mod grpc;
pub mod http;
pub mod hub;
mod metrics;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use hardline_proto::v1::env_service_server::EnvServiceServer;
use tokio::net::TcpListener;

pub use auth::Auth;
pub use hub::{Hub, Limits};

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
        .tcp_nodelay(true)
        .layer(tower::util::MapResponseLayer::new(
            grpc::message_limit_status,
        ))
        .add_service(health_service)
        .add_service(reflection)
        .add_service(service)
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(grpc_listener),
            stopped(stop_rx.clone()),
        );

    let app = http::router(hub.clone(), auth);
    let http = axum::serve(http_listener, app).with_graceful_shutdown(stopped(stop_rx));

    let (grpc_result, http_result) = tokio::join!(grpc, async { http.await });
    reaper.abort();
    grpc_result?;
    http_result?;
    tracing::info!("shut down");
    Ok(())
}
