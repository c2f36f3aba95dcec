//! The `env-server` command line: flags → [`ServerConfig`], logging, signals. The binary is
//! one call to [`run`], so test crates can build the same server as a binary of their own.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use crate::{
    serve, Auth, ConnLimits, Limits, ServerConfig, ServerTls, DEFAULT_SHUTDOWN_GRACE,
    INSTANCE_BYTES_RANGE,
};
use clap::Parser;

/// Serves hardline environments over gRPC and HTTP JSON. Loopback unless told otherwise; port 0
/// picks a free port (the bound addresses are printed on stdout).
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// gRPC listen address: `ip:port`, `host:port` (resolved; `localhost:50051`), or either
    /// behind `http://` / `https://` as clients write it.
    #[arg(long, env = "HARDLINE_GRPC_ADDR", default_value = "127.0.0.1:50051",
          value_parser = listen_addr)]
    grpc_addr: SocketAddr,
    /// HTTP JSON listen address, in the same forms as `--grpc-addr`.
    #[arg(long, env = "HARDLINE_HTTP_ADDR", default_value = "127.0.0.1:8080",
          value_parser = listen_addr)]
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
    /// The longest one call may run, milliseconds; a gRPC client's shorter deadline
    /// (`grpc-timeout`) wins. Past it the call answers DEADLINE_EXCEEDED: a call that changes
    /// no state (Cost, Rollout, ComputeReward, Snapshot, Render) leaves its handle usable, one
    /// that does (Reset, Step, Restore) closes it, as its outcome is unknown.
    #[arg(long, default_value_t = Limits::default().call_timeout.as_millis() as u64)]
    call_timeout_ms: u64,
    /// Most bytes one instance may hold, by its env's memory bound (a stated function of the
    /// config: see RELIABILITY.md); Make refuses a config over it (RESOURCE_EXHAUSTED) before
    /// building more than one instance. Valid: 65536 (every instance's floor) to 2^40.
    #[arg(long, default_value_t = Limits::default().max_instance_bytes,
        value_parser = clap::value_parser!(u64).range(*INSTANCE_BYTES_RANGE.start()..=*INSTANCE_BYTES_RANGE.end()))]
    max_instance_bytes: u64,
    /// Open connections per listener (gRPC and HTTP each); one more is refused at once (HTTP
    /// 503, gRPC GOAWAY).
    #[arg(long, default_value_t = ConnLimits::default().max_connections)]
    max_connections: usize,
    /// A connection must send its first bytes, and an HTTP request its whole head, within
    /// this, milliseconds.
    #[arg(long, default_value_t = ConnLimits::default().header_timeout.as_millis() as u64)]
    header_timeout_ms: u64,
    /// A connection with no request in flight this long is closed, milliseconds.
    #[arg(long, default_value_t = ConnLimits::default().idle_timeout.as_millis() as u64)]
    conn_idle_timeout_ms: u64,
    /// gRPC (HTTP/2) keepalive: ping a connection silent this long, milliseconds; 0: never.
    #[arg(long, default_value_t = ConnLimits::default().keepalive_interval.map_or(0, |d| d.as_millis() as u64))]
    grpc_keepalive_ms: u64,
    /// ... and close it if the ping is not answered within this, milliseconds.
    #[arg(long, default_value_t = ConnLimits::default().keepalive_timeout.as_millis() as u64)]
    grpc_keepalive_timeout_ms: u64,
    /// After SIGINT/SIGTERM, in-flight calls may finish for this long, milliseconds; then what
    /// is left is cut short (and logged) and the process exits 0.
    #[arg(long, default_value_t = DEFAULT_SHUTDOWN_GRACE.as_millis() as u64)]
    shutdown_grace_ms: u64,
    /// After SIGINT/SIGTERM, keep serving the handles that exist for this long, milliseconds
    /// (0..=600000), while refusing new ones (Make answers UNAVAILABLE) and reporting health
    /// NOT_SERVING, before the GOAWAY and the grace period: a readiness probe then sees the
    /// pod drain and its Service stops sending it clients. Keep it plus the grace inside the
    /// pod's terminationGracePeriodSeconds.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=600_000))]
    drain_delay_ms: u64,
    /// Token file (`<token> <tenant>` per line); with it every call needs a bearer token, and
    /// so do `/metrics` and gRPC reflection unless `--public-introspection`.
    #[arg(long)]
    auth_tokens: Option<PathBuf>,
    /// With `--auth-tokens`, leave `/metrics` (server-wide counts of every tenant) and gRPC
    /// reflection (the schema) open to callers without a token. Health checks are always open.
    #[arg(long)]
    public_introspection: bool,
    /// TLS on both listeners: this server's certificate chain, PEM (its own certificate first,
    /// then any intermediates). Needs `--tls-key`. gRPC is then served over h2 with ALPN `h2`,
    /// the JSON API over https with ALPN `http/1.1`; plaintext clients are refused.
    #[arg(long, requires = "tls_key", value_name = "PEM")]
    tls_cert: Option<PathBuf>,
    /// The private key of `--tls-cert`, PEM (PKCS#8, PKCS#1 or SEC1). Needs `--tls-cert`.
    #[arg(long, requires = "tls_cert", value_name = "PEM")]
    tls_key: Option<PathBuf>,
    /// Mutual TLS: clients must present a certificate issued by one of the CAs in this PEM
    /// file, or the handshake fails. Needs `--tls-cert` and `--tls-key`.
    #[arg(long, requires = "tls_cert", value_name = "PEM")]
    tls_client_ca: Option<PathBuf>,
    /// A folder of training runs (`agent train --out` folders) whose curves `/ui/runs` shows:
    /// the server reads `metrics.jsonl` of its immediate subfolders and nothing else. Off by
    /// default.
    #[arg(long, value_name = "DIR")]
    runs_dir: Option<PathBuf>,
    /// Threads of the async runtime that serve connections (env work runs on a separate
    /// blocking pool); default: one per CPU.
    #[arg(long)]
    io_threads: Option<usize>,
}

/// A listen address as a person writes it: `ip:port`, `[v6]:port`, `host:port` (its first
/// address), each optionally behind `http://` or `https://` (a client's URL pasted as is; TLS
/// is chosen by `--tls-cert`, not by the scheme) and a trailing `/`.
fn listen_addr(text: &str) -> Result<SocketAddr, String> {
    let bare = text
        .strip_prefix("http://")
        .or_else(|| text.strip_prefix("https://"))
        .unwrap_or(text)
        .trim_end_matches('/');
    if let Ok(addr) = bare.parse::<SocketAddr>() {
        return Ok(addr);
    }
    let Some((host, port)) = bare.rsplit_once(':') else {
        return Err(format!(
            "`{text}` has no port: write host:port, e.g. 127.0.0.1:50051 or localhost:50051"
        ));
    };
    if port.parse::<u16>().is_err() {
        return Err(format!(
            "`{port}` in `{text}` is not a port number (0..=65535)"
        ));
    }
    use std::net::ToSocketAddrs;
    bare.to_socket_addrs()
        .map_err(|e| format!("cannot resolve `{host}` of `{text}`: {e}"))?
        .next()
        .ok_or_else(|| format!("`{host}` of `{text}` resolves to no address"))
}

/// Parses the process's arguments and serves until SIGINT or SIGTERM.
pub fn run() -> anyhow::Result<()> {
    serve_args(Args::parse())
}

/// [`run`] with the arguments given (the first is the program's name, as in `argv`): the
/// Python package's `python -m hardline.serve` serves through this.
pub fn run_from(argv: impl IntoIterator<Item = String>) -> anyhow::Result<()> {
    serve_args(Args::try_parse_from(argv)?)
}

fn serve_args(args: Args) -> anyhow::Result<()> {
    let mut runtime = tokio::runtime::Builder::new_multi_thread();
    if let Some(n) = args.io_threads {
        runtime.worker_threads(n.max(1));
    }
    let runtime = runtime.enable_all().build()?;
    let result = runtime.block_on(run_async(args));
    // Env work that overran its deadline may still be running on the blocking pool; dropping
    // the runtime would wait for it. The process is ending: leave it.
    runtime.shutdown_timeout(Duration::from_millis(100));
    result
}

async fn run_async(args: Args) -> anyhow::Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a person at a terminal, not in a log file.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        // A second server in one process (Python's `serve` called twice) keeps the first's.
        .try_init();
    let auth = match &args.auth_tokens {
        Some(path) => Auth::from_file(path)?,
        None => Auth::default(),
    };
    // clap's `requires` has made sure the certificate and key come together.
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(ServerTls::from_files(
            cert,
            key,
            args.tls_client_ca.as_deref(),
        )?),
        _ => None,
    };
    let config = ServerConfig {
        grpc_addr: args.grpc_addr,
        http_addr: args.http_addr,
        limits: Limits {
            max_instances: args.max_instances,
            max_instances_per_handle: args.max_instances_per_handle,
            max_message_bytes: args.max_message_bytes,
            idle_timeout: Duration::from_millis(args.idle_timeout_ms),
            call_timeout: Duration::from_millis(args.call_timeout_ms),
            max_instance_bytes: args.max_instance_bytes,
        },
        auth,
        connections: ConnLimits {
            max_connections: args.max_connections.max(1),
            header_timeout: Duration::from_millis(args.header_timeout_ms),
            idle_timeout: Duration::from_millis(args.conn_idle_timeout_ms),
            keepalive_interval: (args.grpc_keepalive_ms > 0)
                .then(|| Duration::from_millis(args.grpc_keepalive_ms)),
            keepalive_timeout: Duration::from_millis(args.grpc_keepalive_timeout_ms),
        },
        shutdown_grace: Duration::from_millis(args.shutdown_grace_ms),
        drain_delay: Duration::from_millis(args.drain_delay_ms),
        public_introspection: args.public_introspection,
        tls,
        runs: args
            .runs_dir
            .as_deref()
            .map(crate::runs::RunsDir::new)
            .transpose()?,
    };
    let auth_on = config.auth.enabled();
    let (tls_on, mutual_tls) = config
        .tls
        .as_ref()
        .map_or((false, false), |t| (true, t.mutual()));
    serve(
        config,
        |bound| {
            tracing::info!(
                grpc = %bound.grpc,
                http = %bound.http,
                auth = auth_on,
                tls = tls_on,
                mutual_tls,
                "listening"
            );
            // One machine-readable line for scripts and tests that start the server on port 0;
            // `tls=on` says the addresses want https:// (and, with mutual TLS, a client
            // certificate).
            let tls_mode = match (tls_on, mutual_tls) {
                (false, _) => "off",
                (true, false) => "on",
                (true, true) => "mutual",
            };
            println!(
                "env-server listening grpc={} http={} tls={tls_mode}",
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
    tracing::info!("shutdown signal received");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listen_addresses_take_every_form_a_person_writes() {
        let loopback: SocketAddr = "127.0.0.1:50051".parse().unwrap();
        for text in [
            "127.0.0.1:50051",
            "http://127.0.0.1:50051",
            "https://127.0.0.1:50051/",
        ] {
            assert_eq!(listen_addr(text).unwrap(), loopback, "{text}");
        }
        assert!(listen_addr("localhost:50051").unwrap().ip().is_loopback());
        assert_eq!(listen_addr("[::1]:0").unwrap().port(), 0);
        assert!(listen_addr("localhost").unwrap_err().contains("no port"));
        assert!(listen_addr("localhost:http2")
            .unwrap_err()
            .contains("not a port number"));
        assert!(listen_addr("no-such-host.invalid:1")
            .unwrap_err()
            .contains("cannot resolve"));
    }
}
