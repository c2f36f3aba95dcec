//! Helpers of the cross-process tests: the real server as a child process (through
//! `hardline_server::ServerProcess`, the workspace's one launcher) with the clients that talk
//! to it.

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use hardline_client::http::HttpClient;
use hardline_client::BlockingClient;
use hardline_server::ServerProcess;

/// The env-server binary of this crate, on free loopback ports; killed on drop.
pub struct Server {
    process: ServerProcess,
    pub grpc: SocketAddr,
    pub http: SocketAddr,
}

impl Server {
    /// Starts the server with `extra_args`; `binary` is `env!("CARGO_BIN_EXE_hardline-test-server")`
    /// of the calling test.
    pub fn start_binary(binary: &Path, extra_args: &[&str]) -> Server {
        let process = ServerProcess::start(binary, extra_args).expect("start env-server");
        Server {
            grpc: process.grpc,
            http: process.http,
            process,
        }
    }

    pub fn grpc_url(&self) -> String {
        self.process.grpc_url()
    }

    /// The server process's id (for its resident set in /proc).
    pub fn pid(&self) -> u32 {
        self.process.pid()
    }

    pub fn client(&self) -> BlockingClient {
        BlockingClient::connect(&self.grpc_url()).expect("connect")
    }

    pub fn http(&self) -> HttpClient {
        HttpClient::connect(self.http).expect("connect http")
    }

    /// Sends SIGTERM and waits (up to 10 s) for the process to exit.
    pub fn terminate(mut self) -> std::process::ExitStatus {
        self.process
            .terminate(Duration::from_secs(10))
            .expect("kill -TERM")
            .expect("env-server ignored SIGTERM")
    }
}

/// A deterministic, varied action sequence.
pub fn action(t: usize, i: usize) -> f32 {
    (((t * 7 + i * 13) % 17) as f32 / 4.0) - 2.0
}

/// The server's live instances, the `hardline_live_instances` gauge of `/metrics` at `http`.
pub fn live_instances(http: SocketAddr) -> u64 {
    let body = HttpClient::connect(http)
        .expect("connect http")
        .request("GET", "/metrics", b"")
        .expect("GET /metrics")
        .body;
    String::from_utf8_lossy(&body)
        .lines()
        .find_map(|l| l.strip_prefix("hardline_live_instances "))
        .expect("hardline_live_instances in /metrics")
        .trim()
        .parse()
        .expect("a count")
}
