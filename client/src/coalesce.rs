//! The client's TCP connections, with their writes coalesced: a gRPC call leaves as one segment.
//!
//! hyper's HTTP/2 client writes a unary request in two flushes — the HEADERS frame when the
//! stream opens, the DATA frame once the body task has been given send capacity, a task poll
//! later — so each call cost two `writev`s here and, on the server, two wake-ups and two reads
//! for one request. [`Coalesce`] keeps what is written until a flush, and lets the first flush
//! of each batch of writes wait one turn of the runtime (the task wakes itself at once), so that
//! the frames the other tasks queue in that turn go out in the same write.
//!
//! Only on a current-thread runtime (the [`BlockingClient`](crate::BlockingClient)'s), where
//! that turn is this thread's own next task. On a multi-thread runtime a task that wakes itself
//! also wakes an idle worker to look for work — on the server's side, where the same scheme was
//! tried for replies, that cost more than the write it saved — so there writes pass straight
//! through, as without the wrapper.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::task::{ready, Context, Poll};

use hyper_util::rt::TokioIo;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tonic::transport::Uri;

/// Past this many buffered bytes a write goes straight to the socket (large messages are
/// many frames already; copying them buys nothing).
const MAX_BUFFERED: usize = 64 << 10;

/// A socket whose writes wait for a flush, and whose flushes wait one turn of the runtime.
pub(crate) struct Coalesce<T> {
    io: T,
    out: Vec<u8>,
    sent: usize,
    yielded: bool,
    /// Whether to coalesce at all (else every call passes straight through).
    enabled: bool,
}

impl<T> Coalesce<T> {
    pub(crate) fn new(io: T, enabled: bool) -> Self {
        Self {
            io,
            out: Vec::new(),
            sent: 0,
            yielded: false,
            enabled,
        }
    }
}

impl<T: AsyncWrite + Unpin> Coalesce<T> {
    /// Writes out everything buffered.
    fn poll_drain(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while self.sent < self.out.len() {
            let n = ready!(Pin::new(&mut self.io).poll_write(cx, &self.out[self.sent..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            self.sent += n;
        }
        self.out.clear();
        self.sent = 0;
        Poll::Ready(Ok(()))
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for Coalesce<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Coalesce<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let me = &mut *self;
        if !me.enabled {
            return Pin::new(&mut me.io).poll_write(cx, buf);
        }
        if me.out.len() + buf.len() > MAX_BUFFERED {
            ready!(me.poll_drain(cx))?;
            if buf.len() > MAX_BUFFERED {
                return Pin::new(&mut me.io).poll_write(cx, buf);
            }
        }
        me.out.extend_from_slice(buf);
        Poll::Ready(Ok(buf.len()))
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let me = &mut *self;
        if me.out.len() > me.sent && !me.yielded {
            // One turn for the tasks already woken (a request's body after its headers).
            me.yielded = true;
            cx.waker().wake_by_ref();
            return Poll::Pending;
        }
        ready!(me.poll_drain(cx))?;
        me.yielded = false;
        Pin::new(&mut me.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let me = &mut *self;
        ready!(me.poll_drain(cx))?;
        Pin::new(&mut me.io).poll_shutdown(cx)
    }
}

/// Connects a channel's TCP socket (Nagle off, as tonic's own connector does) behind
/// [`Coalesce`]; TLS, when configured, is layered on top by tonic.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Connector;

impl tower::Service<Uri> for Connector {
    type Response = TokioIo<Coalesce<TcpStream>>;
    type Error = io::Error;
    type Future = Pin<Box<dyn Future<Output = io::Result<Self::Response>> + Send>>;

    fn poll_ready(&mut self, _: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, uri: Uri) -> Self::Future {
        Box::pin(async move {
            let host = uri
                .host()
                .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "no host"))?;
            // An IPv6 literal comes bracketed.
            let host = host.trim_start_matches('[').trim_end_matches(']');
            let port = uri.port_u16().unwrap_or(match uri.scheme_str() {
                Some("https") => 443,
                _ => 80,
            });
            let stream = TcpStream::connect((host, port)).await?;
            stream.set_nodelay(true)?;
            // The connection is driven by the runtime this runs on.
            let current_thread = tokio::runtime::Handle::try_current()
                .is_ok_and(|h| h.runtime_flavor() == tokio::runtime::RuntimeFlavor::CurrentThread);
            Ok(TokioIo::new(Coalesce::new(stream, current_thread)))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[test]
    fn without_coalescing_writes_pass_straight_through() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        rt.block_on(async {
            let (a, mut b) = tokio::io::duplex(1 << 10);
            let mut a = Coalesce::new(a, false);
            a.write_all(b"now").await.unwrap();
            let mut got = [0u8; 3];
            b.read_exact(&mut got).await.unwrap();
            assert_eq!(&got, b"now");
        });
    }

    #[test]
    fn writes_wait_for_a_flush_and_arrive_whole_and_in_order() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let (a, mut b) = tokio::io::duplex(1 << 20);
            let mut a = Coalesce::new(a, true);
            a.write_all(b"headers ").await.unwrap();
            a.write_all(b"data").await.unwrap();
            // Nothing has left before the flush.
            let mut probe = [0u8; 1];
            let early =
                tokio::time::timeout(std::time::Duration::from_millis(20), b.read(&mut probe));
            assert!(early.await.is_err(), "a write left before the flush");
            a.flush().await.unwrap();
            let big = vec![7u8; 3 * MAX_BUFFERED];
            a.write_all(&big).await.unwrap();
            a.write_all(b"tail").await.unwrap();
            a.shutdown().await.unwrap();
            let mut got = Vec::new();
            b.read_to_end(&mut got).await.unwrap();
            let mut want = b"headers data".to_vec();
            want.extend_from_slice(&big);
            want.extend_from_slice(b"tail");
            assert!(got == want, "bytes lost or reordered");
        });
    }
}
