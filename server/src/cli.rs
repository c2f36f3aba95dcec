//! The `env-server` command line: flags → [`ServerConfig`], logging, signals. The binary is
//! one call to [`run`], so test crates can build the same server as a binary of their own.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use crate::{serve, Auth, Limits, ServerConfig};
use clap::Parser;

/// Serves hardline environments over gRPC and HTTP JSON. Loopback unless told otherwise; port 0
/// picks a free port (the bound addresses are printed on stdout).
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// gRPC listen address.
    #[arg(long, env = "HARDLINE_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    grpc_addr: SocketAddr,
    /// HTTP JSON listen address.
    #[arg(long, env = "HARDLINE_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    http_addr: SocketAddr,
    /// Instances alive across all handles.
    #[arg(long, default_value_t = Limits::default().max_instances)]
    max_instances: usize,
    /// Instances in one handle.
    #[arg(long, default_value_t = Limits::default().max_instances_per_handle)]
    max_instances_per_handle: usize,
    /// Largest request or response message, bytes (gRPC and HTTP).
    #[arg(long, default_value_t = Limits::default().max_message_bytes)]
    max_message_bytes: usize,
    /// A handle unused this long is closed, milliseconds.
    #[arg(long, default_value_t = Limits::default().idle_timeout.as_millis() as u64)]
    idle_timeout_ms: u64,
    /// Token file (`<token> <tenant>` per line); with it every call needs a bearer token.
    #[arg(long)]
    auth_tokens: Option<PathBuf>,
}

/// Parses the process's arguments and serves until SIGINT or SIGTERM.
pub fn run() -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(run_async())
}

async fn run_async() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let auth = match &args.auth_tokens {
        Some(path) => Auth::from_file(path)?,
        None => Auth::default(),
    };
    let config = ServerConfig {
        grpc_addr: args.grpc_addr,
        http_addr: args.http_addr,
        limits: Limits {
            max_instances: args.max_instances,
            max_instances_per_handle: args.max_instances_per_handle,
            max_message_bytes: args.max_message_bytes,
            idle_timeout: Duration::from_millis(args.idle_timeout_ms),
        },
        auth,
    };
    let auth_on = config.auth.enabled();
    serve(
        config,
        |bound| {
            tracing::info!(grpc = %bound.grpc, http = %bound.http, auth = auth_on, "listening");
            // One machine-readable line for scripts and tests that start the server on port 0.
            println!(
                "env-server listening grpc={} http={}",
                bound.grpc, bound.http
            );
        },
        shutdown_signal(),
    )
    .await
}

/// Completes on SIGINT or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown signal received, finishing in-flight requests");
}
