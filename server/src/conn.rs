//! The connections of both transports, accepted and driven here on hyper (HTTP/1.1 for the JSON
//! API, HTTP/2 for gRPC) so that every one lives under the same limits: at most
//! `max_connections` per listener (the excess is refused at once, never left waiting), a
//! connection that sends nothing within `header_timeout` or sits idle (no request in flight)
//! for `idle_timeout` is closed, HTTP/1 request heads must arrive within `header_timeout`, and
//! HTTP/2 connections are pinged so dead peers are noticed. On shutdown each connection is told
//! to finish (HTTP/1 `connection: close`, HTTP/2 GOAWAY) and whatever is left when the grace
//! period ends is dropped.
//!
//! With TLS each accepted socket is wrapped in a rustls server connection ([`crate::tls`])
//! inside the connection's task, which already holds its slot: the handshake must finish within
//! `header_timeout`, so a peer that starts one and never finishes it holds a slot no longer than
//! a silent plaintext peer. A client that speaks plaintext to a TLS listener is told so in
//! plaintext (HTTP 400, or INVALID_ARGUMENT on each gRPC call) instead of getting a TLS alert
//! it cannot read.

use std::convert::Infallible;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, Response};
use bytes::Bytes;
use http_body_util::BodyExt;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};
use tokio::task::JoinSet;
use tokio_rustls::TlsAcceptor;

/// Connection limits; each has a flag in `env-server`.
#[derive(Debug, Clone)]
pub struct ConnLimits {
    /// Open connections per listener; one more is refused (HTTP 503, HTTP/2 GOAWAY).
    pub max_connections: usize,
    /// A connection must finish its TLS handshake (with TLS on), then send its first bytes, and
    /// an HTTP/1 request its whole head, each within this.
    pub header_timeout: Duration,
    /// A connection with no request in flight for this long is closed.
    pub idle_timeout: Duration,
    /// HTTP/2 (gRPC) keepalive: a PING after this long without frames (`None`: never) ...
    pub keepalive_interval: Option<Duration>,
    /// ... which must be answered within this, or the connection is closed.
    pub keepalive_timeout: Duration,
}

impl Default for ConnLimits {
    fn default() -> Self {
        Self {
            max_connections: 1024,
            header_timeout: Duration::from_secs(10),
            idle_timeout: Duration::from_secs(120),
            keepalive_interval: Some(Duration::from_secs(30)),
            keepalive_timeout: Duration::from_secs(10),
        }
    }
}

/// The wire protocol of a listener.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// HTTP/1.1: the JSON API.
    Http1,
    /// HTTP/2 only: gRPC.
    Http2,
}

/// Refusals being written at once; past this a refused connection is just closed.
const MAX_REFUSING: usize = 64;

/// How long a refusal, or a connection told to close for idling, may take to finish.
const CLOSE_GRACE: Duration = Duration::from_secs(1);

/// What a plaintext client of a TLS listener is told (printable ASCII without `%`, so it needs
/// no escaping as a `grpc-message`).
const PLAINTEXT_TO_TLS: &str =
    "this server speaks TLS only: connect with https:// (and the server's CA)";

/// The first byte of every TLS connection: a handshake record (RFC 8446 §5.1).
const TLS_HANDSHAKE_RECORD: u8 = 0x16;

/// Serves `listener` until `stop` turns true, then lets open connections finish for `grace`
/// and drops the rest. With `tls`, every connection is TLS (ALPN as the acceptor offers).
/// Returns how many connections were cut short.
pub async fn serve<S, B>(
    listener: TcpListener,
    protocol: Protocol,
    service: S,
    limits: ConnLimits,
    tls: Option<TlsAcceptor>,
    mut stop: watch::Receiver<bool>,
    grace: Duration,
) -> usize
where
    S: tower::Service<Request<Incoming>, Response = Response<B>, Error = Infallible>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: axum::body::HttpBody<Data = Bytes> + Send + 'static,
    B::Error: Into<axum::BoxError>,
{
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let refusing = Arc::new(Semaphore::new(MAX_REFUSING));
    let (drain_tx, drain_rx) = watch::channel(false);
    let mut conns = JoinSet::new();
    loop {
        tokio::select! {
            _ = stop.wait_for(|&s| s) => break,
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
            accepted = listener.accept() => {
                let stream = match accepted {
                    Ok((stream, _)) => stream,
                    Err(e) => {
                        // Out of file descriptors and the like: back off instead of spinning.
                        tracing::warn!(error = %e, "accept failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                // Nagle off, as tonic does: a reply written in two parts would otherwise wait
                // ~40 ms for the peer's delayed ACK.
                let _ = stream.set_nodelay(true);
                match slots.clone().try_acquire_owned() {
                    Ok(permit) => {
                        conns.spawn(connection(
                            stream,
                            protocol,
                            service.clone(),
                            limits.clone(),
                            tls.clone(),
                            drain_rx.clone(),
                            permit,
                        ));
                    }
                    Err(_) => {
                        tracing::debug!(max = limits.max_connections, "refused a connection: at the limit");
                        if let Ok(permit) = refusing.clone().try_acquire_owned() {
                            let refusal = Refusal::Full { max: limits.max_connections };
                            tokio::spawn(refuse_over(stream, tls.clone(), protocol, refusal, permit));
                        }
                    }
                }
            }
        }
    }
    drop(listener);
    let _ = drain_tx.send(true);
    let deadline = tokio::time::sleep(grace);
    tokio::pin!(deadline);
    loop {
        tokio::select! {
            next = conns.join_next() => if next.is_none() { return 0 },
            _ = &mut deadline => break,
        }
    }
    let cut = conns.len();
    conns.abort_all();
    cut
}

/// Why a connection is answered with an error and closed instead of served.
#[derive(Debug, Clone, Copy)]
enum Refusal {
    /// Over the connection cap: retry later.
    Full { max: usize },
    /// Plaintext sent to a TLS listener: it will never work as sent.
    PlaintextToTls,
}

/// [`refuse`] in the protocol the client speaks: over TLS when the listener has TLS and the
/// client opened with a TLS handshake (the handshake bounded like the refusal), in plaintext
/// otherwise.
async fn refuse_over(
    stream: TcpStream,
    tls: Option<TlsAcceptor>,
    protocol: Protocol,
    refusal: Refusal,
    _refusing: OwnedSemaphorePermit,
) {
    let Some(acceptor) = tls else {
        return refuse(stream, protocol, refusal).await;
    };
    let _ = tokio::time::timeout(CLOSE_GRACE, async {
        if opens_with_tls(&stream).await? {
            let stream = acceptor.accept(stream).await?;
            refuse(stream, protocol, refusal).await;
        } else {
            refuse(stream, protocol, refusal).await;
        }
        Ok::<_, io::Error>(())
    })
    .await;
}

/// Whether the client's first byte opens a TLS handshake (waits for it; EOF is "no").
async fn opens_with_tls(stream: &TcpStream) -> io::Result<bool> {
    let mut first = [0u8; 1];
    Ok(stream.peek(&mut first).await? == 1 && first[0] == TLS_HANDSHAKE_RECORD)
}

/// Answers a connection with `refusal` and closes it: HTTP/1 an error status with a JSON
/// `{code, message}` body, HTTP/2 a SETTINGS frame then GOAWAY saying why.
async fn refuse<IO>(mut stream: IO, protocol: Protocol, refusal: Refusal)
where
    IO: AsyncRead + AsyncWrite + Unpin,
{
    let (status, code, goaway, why) = match refusal {
        Refusal::Full { max } => (
            "503 Service Unavailable\r\nretry-after: 1",
            "UNAVAILABLE",
            0x7u32, // REFUSED_STREAM: UNAVAILABLE, retry later
            format!("too many connections: this server's limit is {max}; retry later"),
        ),
        Refusal::PlaintextToTls => (
            "400 Bad Request",
            "INVALID_ARGUMENT",
            0x1u32, // PROTOCOL_ERROR: not retryable as sent
            PLAINTEXT_TO_TLS.to_string(),
        ),
    };
    let bytes = match protocol {
        Protocol::Http1 => {
            let body = serde_json::json!({"code": code, "message": why}).to_string();
            format!(
                "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                body.len()
            )
            .into_bytes()
        }
        Protocol::Http2 => {
            let mut frames = vec![0, 0, 0, 0x4, 0, 0, 0, 0, 0]; // SETTINGS, empty
            let len = 8 + why.len();
            frames.extend_from_slice(&(len as u32).to_be_bytes()[1..]);
            frames.extend_from_slice(&[0x7, 0, 0, 0, 0, 0]); // GOAWAY on stream 0
            frames.extend_from_slice(&0u32.to_be_bytes()); // last stream id
            frames.extend_from_slice(&goaway.to_be_bytes());
            frames.extend_from_slice(why.as_bytes());
            frames
        }
    };
    let _ = tokio::time::timeout(CLOSE_GRACE, async {
        stream.write_all(&bytes).await?;
        stream.shutdown().await?;
        // Read what the client sent until it closes, so closing does not reset the connection
        // before the client has read the answer.
        let mut sink = [0u8; 4096];
        while stream.read(&mut sink).await? > 0 {}
        Ok::<_, io::Error>(())
    })
    .await;
}

/// What a connection is doing, for the idle rule.
struct Activity {
    opened: Instant,
    /// Any byte read yet.
    heard: AtomicBool,
    requests: AtomicU64,
    in_flight: AtomicUsize,
    /// Milliseconds after `opened` of the last request start or end.
    last_ms: AtomicU64,
}

impl Activity {
    fn touch(&self) {
        self.last_ms
            .store(self.opened.elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    /// Why the connection should be closed now, if it should.
    fn idle(&self, limits: &ConnLimits) -> Option<&'static str> {
        if self.in_flight.load(Ordering::SeqCst) > 0 {
            return None;
        }
        let now = self.opened.elapsed();
        if !self.heard.load(Ordering::Relaxed) && now >= limits.header_timeout {
            return Some("sent nothing within the header timeout");
        }
        let last = Duration::from_millis(self.last_ms.load(Ordering::Relaxed));
        if now.saturating_sub(last) >= limits.idle_timeout {
            return Some("idle");
        }
        None
    }
}

/// The TLS side of an accepted socket, within `header_timeout`; `None` (and the reason logged)
/// when the handshake failed, took too long, or the client spoke plaintext (which is answered
/// before the socket is closed).
async fn handshake(
    stream: TcpStream,
    acceptor: TlsAcceptor,
    protocol: Protocol,
    header_timeout: Duration,
) -> Option<tokio_rustls::server::TlsStream<TcpStream>> {
    let started = tokio::time::timeout(header_timeout, async {
        if !opens_with_tls(&stream).await? {
            return Ok(Err(stream));
        }
        acceptor.accept(stream).await.map(Ok)
    })
    .await;
    match started {
        Ok(Ok(Ok(tls))) => Some(tls),
        Ok(Ok(Err(plaintext))) => {
            tracing::debug!("refused a connection: plaintext on a TLS listener");
            match protocol {
                Protocol::Http1 => refuse(plaintext, protocol, Refusal::PlaintextToTls).await,
                Protocol::Http2 => refuse_grpc_calls(plaintext).await,
            }
            None
        }
        Ok(Err(e)) => {
            tracing::debug!(error = %e, "TLS handshake failed");
            None
        }
        Err(_) => {
            tracing::debug!("closing a connection: no TLS handshake within the header timeout");
            None
        }
    }
}

/// Answers every gRPC call a plaintext HTTP/2 client sends within [`CLOSE_GRACE`] with
/// INVALID_ARGUMENT "speaks TLS only", then closes. A GOAWAY before any stream, as for the
/// connection cap, would be retried at once and forever by gRPC clients that retry refused
/// streams transparently (grpc-core does, till the call's deadline); a status on the call is
/// final and says why.
async fn refuse_grpc_calls(stream: TcpStream) {
    let answer = hyper::service::service_fn(|_request: Request<Incoming>| async {
        Response::builder()
            .header("content-type", "application/grpc")
            .header("grpc-status", "3") // INVALID_ARGUMENT: not retryable as sent
            .header("grpc-message", PLAINTEXT_TO_TLS)
            .body(http_body_util::Empty::<Bytes>::new())
    });
    let conn = hyper::server::conn::http2::Builder::new(TokioExecutor::new())
        .timer(TokioTimer::new())
        .serve_connection(TokioIo::new(stream), answer);
    let mut conn = std::pin::pin!(conn);
    if tokio::time::timeout(CLOSE_GRACE, conn.as_mut())
        .await
        .is_err()
    {
        conn.as_mut().graceful_shutdown();
        let _ = tokio::time::timeout(CLOSE_GRACE, conn).await;
    }
}

async fn connection<S, B>(
    stream: TcpStream,
    protocol: Protocol,
    service: S,
    limits: ConnLimits,
    tls: Option<TlsAcceptor>,
    drain: watch::Receiver<bool>,
    _slot: OwnedSemaphorePermit,
) where
    S: tower::Service<Request<Incoming>, Response = Response<B>, Error = Infallible>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: axum::body::HttpBody<Data = Bytes> + Send + 'static,
    B::Error: Into<axum::BoxError>,
{
    // `_slot` is held until this returns: the handshake counts against the cap.
    match tls {
        None => serve_connection(stream, protocol, service, limits, drain).await,
        Some(acceptor) => {
            let header_timeout = limits.header_timeout;
            if let Some(stream) = handshake(stream, acceptor, protocol, header_timeout).await {
                serve_connection(stream, protocol, service, limits, drain).await;
            }
        }
    }
}

/// Serves one connection (plaintext or the TLS stream over it) until it ends, idles or drains.
async fn serve_connection<IO, S, B>(
    stream: IO,
    protocol: Protocol,
    service: S,
    limits: ConnLimits,
    mut drain: watch::Receiver<bool>,
) where
    IO: AsyncRead + AsyncWrite + Unpin + Send + 'static,
    S: tower::Service<Request<Incoming>, Response = Response<B>, Error = Infallible>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: axum::body::HttpBody<Data = Bytes> + Send + 'static,
    B::Error: Into<axum::BoxError>,
{
    let activity = Arc::new(Activity {
        opened: Instant::now(),
        heard: AtomicBool::new(false),
        requests: AtomicU64::new(0),
        in_flight: AtomicUsize::new(0),
        last_ms: AtomicU64::new(0),
    });
    let io = TokioIo::new(Heard {
        inner: stream,
        activity: activity.clone(),
    });
    let service = TowerToHyperService::new(Tracked {
        inner: service,
        activity: activity.clone(),
    });
    match protocol {
        Protocol::Http1 => {
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(limits.header_timeout);
            let conn = builder.serve_connection(io, service);
            drive(
                conn,
                |c| c.graceful_shutdown(),
                &activity,
                &limits,
                &mut drain,
            )
            .await;
        }
        Protocol::Http2 => {
            let mut builder = hyper::server::conn::http2::Builder::new(TokioExecutor::new());
            builder
                .timer(TokioTimer::new())
                .keep_alive_interval(limits.keepalive_interval)
                .keep_alive_timeout(limits.keepalive_timeout);
            let conn = builder.serve_connection(io, service);
            drive(
                conn,
                |c| c.graceful_shutdown(),
                &activity,
                &limits,
                &mut drain,
            )
            .await;
        }
    }
}

/// Runs a connection to its end, closing it when it idles or the server drains.
async fn drive<C, E>(
    conn: C,
    shutdown: impl Fn(Pin<&mut C>),
    activity: &Activity,
    limits: &ConnLimits,
    drain: &mut watch::Receiver<bool>,
) where
    C: Future<Output = Result<(), E>>,
    E: std::fmt::Display,
{
    let mut conn = std::pin::pin!(conn);
    let period = (limits.header_timeout.min(limits.idle_timeout) / 4)
        .clamp(Duration::from_millis(20), Duration::from_secs(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // When set: drop the connection at this instant if it has not ended by itself.
    let mut closing: Option<Instant> = None;
    let mut draining = false;
    loop {
        tokio::select! {
            result = conn.as_mut() => {
                if let Err(e) = result {
                    tracing::debug!(error = %e, "connection ended with an error");
                }
                return;
            }
            _ = drain.wait_for(|&d| d), if !draining => {
                // The accept loop drops what is left when the grace period ends.
                draining = true;
                shutdown(conn.as_mut());
            }
            _ = tick.tick() => match closing {
                Some(at) if Instant::now() >= at => return,
                Some(_) => {}
                None if draining => {}
                None => {
                    if let Some(why) = activity.idle(limits) {
                        tracing::debug!(why, "closing a connection");
                        shutdown(conn.as_mut());
                        closing = Some(Instant::now() + CLOSE_GRACE);
                    }
                }
            },
        }
    }
}

/// The socket (or its TLS stream), noting when the first bytes arrive.
struct Heard<IO> {
    inner: IO,
    activity: Arc<Activity>,
}

impl<IO: AsyncRead + Unpin> AsyncRead for Heard<IO> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let result = Pin::new(&mut self.inner).poll_read(cx, buf);
        if buf.filled().len() > before {
            self.activity.heard.store(true, Ordering::Relaxed);
        }
        result
    }
}

impl<IO: AsyncWrite + Unpin> AsyncWrite for Heard<IO> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// The service, counting each request as in flight until its response body is done (a gRPC
/// Session stream stays in flight while it is open).
#[derive(Clone)]
struct Tracked<S> {
    inner: S,
    activity: Arc<Activity>,
}

/// One request in flight.
struct Busy(Arc<Activity>);

impl Busy {
    fn new(activity: Arc<Activity>) -> Self {
        activity.requests.fetch_add(1, Ordering::Relaxed);
        activity.in_flight.fetch_add(1, Ordering::SeqCst);
        activity.touch();
        Self(activity)
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.touch();
        self.0.in_flight.fetch_sub(1, Ordering::SeqCst);
    }
}

impl<S, B> tower::Service<Request<Incoming>> for Tracked<S>
where
    S: tower::Service<Request<Incoming>, Response = Response<B>, Error = Infallible>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: axum::body::HttpBody<Data = Bytes> + Send + 'static,
    B::Error: Into<axum::BoxError>,
{
    type Response = Response<Body>;
    type Error = Infallible;
    type Future = Pin<Box<dyn Future<Output = Result<Response<Body>, Infallible>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: Request<Incoming>) -> Self::Future {
        let busy = Busy::new(self.activity.clone());
        let response = self.inner.call(request);
        Box::pin(async move {
            let response = response.await?;
            Ok(response.map(move |body| {
                Body::new(body.map_frame(move |frame| {
                    let _ = &busy;
                    frame
                }))
            }))
        })
    }
}
