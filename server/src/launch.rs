//! Starting env-servers for tests, benchmarks and tools — the one launcher of the workspace:
//! [`LocalServer`] serves in this process on a background thread (real sockets, its own
//! runtime), [`ServerProcess`] runs an `env-server` binary on free loopback ports and reads the
//! addresses it prints.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::{serve, Auth, Bound, Limits, ServerConfig};

/// How long a server may take to bind before starting it counts as failed.
const BIND_TIMEOUT: Duration = Duration::from_secs(30);

/// An env-server served in this process on loopback ports, on a thread with its own
/// `workers`-thread tokio runtime (so it competes with the caller the way a separate process
/// on the same machine would). Dropping it shuts the server down and joins the thread.
pub struct LocalServer {
    pub bound: Bound,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LocalServer {
    /// Serves with default limits and no auth on free loopback ports.
    pub fn start() -> anyhow::Result<Self> {
        Self::start_with(Limits::default(), Auth::default(), 1)
    }

    pub fn start_with(limits: Limits, auth: Auth, workers: usize) -> anyhow::Result<Self> {
        let (tx, rx) = mpsc::channel();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("env-server".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(workers.max(1))
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = tx.send(Err(e.to_string()));
                        return;
                    }
                };
                rt.block_on(async move {
                    let config = ServerConfig::loopback(limits, auth);
                    let bound = tx.clone();
                    let shutdown = async move {
                        let _ = stopped.await;
                    };
                    if let Err(e) = serve(config, move |b| drop(bound.send(Ok(b))), shutdown).await
                    {
                        let _ = tx.send(Err(e.to_string()));
                    }
                });
                // Do not wait for env work that overran its deadline.
                rt.shutdown_timeout(Duration::from_millis(100));
            })?;
        let bound = rx
            .recv_timeout(BIND_TIMEOUT)
            .map_err(|_| anyhow::anyhow!("the in-process env-server did not bind within 30 s"))?
            .map_err(|e| anyhow::anyhow!("the in-process env-server failed: {e}"))?;
        Ok(Self {
            bound,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    /// The gRPC endpoint, `http://127.0.0.1:PORT`.
    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.bound.grpc)
    }

    /// Leaves the server running for the rest of the process (e.g. a benchmark's).
    pub fn detach(mut self) -> String {
        let url = self.grpc_url();
        if let Some(stop) = self.stop.take() {
            std::mem::forget(stop);
        }
        self.thread.take();
        url
    }
}

impl Drop for LocalServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// An `env-server` binary run as a child process on free loopback ports; killed on drop.
pub struct ServerProcess {
    child: Child,
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    /// Whether it serves TLS (it printed `tls=on` or `tls=mutual`): its URLs are https://.
    pub tls: bool,
}

impl ServerProcess {
    /// Starts `binary` with `--grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0` and `extra_args`,
    /// and waits for the line it prints with the bound addresses.
    pub fn start(binary: &Path, extra_args: &[&str]) -> anyhow::Result<Self> {
        Self::start_on(binary, [127, 0, 0, 1].into(), 0, extra_args)
    }

    /// [`ServerProcess::start`] with gRPC on `ip:grpc_port` (0: a free port) and HTTP on a
    /// free port of `ip`: several servers on one port of different loopback addresses
    /// (127.0.0.2, `::1`) stand for the pods behind one name.
    pub fn start_on(
        binary: &Path,
        ip: std::net::IpAddr,
        grpc_port: u16,
        extra_args: &[&str],
    ) -> anyhow::Result<Self> {
        let grpc = SocketAddr::new(ip, grpc_port).to_string();
        let http = SocketAddr::new(ip, 0).to_string();
        let mut child = Command::new(binary)
            .args(["--grpc-addr", &grpc, "--http-addr", &http])
            .args(extra_args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting {binary:?}: {e}"))?;
        let stdout = child.stdout.take().expect("stdout is piped");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let line = match rx.recv_timeout(BIND_TIMEOUT) {
            Ok(line) => line,
            Err(_) => {
                let _ = child.kill();
                anyhow::bail!("{binary:?} printed no addresses within 30 s");
            }
        };
        let addr = |key: &str| -> anyhow::Result<SocketAddr> {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(key))
                .ok_or_else(|| anyhow::anyhow!("no {key} in {line:?}"))?
                .parse()
                .map_err(|e| anyhow::anyhow!("{key} in {line:?}: {e}"))
        };
        // A server that prints no `tls=` predates TLS: plaintext.
        let tls = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("tls="))
            .is_some_and(|mode| mode != "off");
        Ok(Self {
            grpc: addr("grpc=")?,
            http: addr("http=")?,
            tls,
            child,
        })
    }

    fn scheme(&self) -> &'static str {
        if self.tls {
            "https"
        } else {
            "http"
        }
    }

    /// The gRPC endpoint, `http://127.0.0.1:PORT` (`https://` with TLS).
    pub fn grpc_url(&self) -> String {
        format!("{}://{}", self.scheme(), self.grpc)
    }

    /// The JSON API's base URL, `http://127.0.0.1:PORT` (`https://` with TLS).
    pub fn http_url(&self) -> String {
        format!("{}://{}", self.scheme(), self.http)
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends SIGTERM and waits up to `patience` for the process to exit; `None` if it did not.
    pub fn terminate(&mut self, patience: Duration) -> anyhow::Result<Option<ExitStatus>> {
        Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()?;
        let deadline = Instant::now() + patience;
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(Some(status));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
