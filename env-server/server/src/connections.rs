//! The connections a server accepts, over TCP or a Unix-domain socket alike: at most
//! `max_connections` at once (one more is closed at once), closed if it sends nothing within
//! the handshake timeout (a socket held open without speaking HTTP/2) or if it has had no
//! call in progress for the idle timeout; a TCP one also with TCP keepalive and no Nagle.
//!
//! On shutdown, a socket that never spoke HTTP/2 is closed at once, and a connection with no
//! call in progress once it has been quiet for [`SHUTDOWN_SETTLE`], so idle sockets (and
//! clients that never answer the GOAWAY) do not hold the exit up; one in a call gets the
//! graceful GOAWAY: its calls finish and their answers go out, within the grace period.
//!
//! A call's beginning and end are told to the connection's [`Activity`] by the wire layer
//! (`wire_status`), which finds it in the request's extensions (tonic puts the IO's
//! `Connected::ConnectInfo` there). HTTP/2 keepalive pings (set on the server builder) close
//! a peer that stopped answering; they do not count as activity.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpStream, UnixStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::Sleep;
use tokio_stream::{Stream, StreamExt};

/// Limits on connections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConnLimits {
    /// Connections open at once; one more is closed as soon as it is accepted.
    pub max_connections: usize,
    /// A connection that sends no byte within this of being accepted is closed.
    pub handshake_timeout: Duration,
    /// A connection with no call in progress for this long is closed (a client reconnects
    /// on its next call).
    pub idle_timeout: Duration,
}

impl Default for ConnLimits {
    fn default() -> Self {
        Self {
            max_connections: 256,
            handshake_timeout: Duration::from_secs(10),
            idle_timeout: Duration::from_secs(600),
        }
    }
}

#[derive(Debug)]
struct ActivityState {
    epoch: Instant,
    /// When the last call began or ended, ms since `epoch`.
    last_ms: AtomicU64,
    open_calls: AtomicUsize,
}

/// A connection's calls in progress and the time of the last one (its `ConnectInfo`).
#[derive(Debug, Clone)]
pub struct Activity(Arc<ActivityState>);

impl Activity {
    fn new() -> Self {
        Self(Arc::new(ActivityState {
            epoch: Instant::now(),
            last_ms: AtomicU64::new(0),
            open_calls: AtomicUsize::new(0),
        }))
    }

    fn touch(&self) {
        self.0
            .last_ms
            .store(self.0.epoch.elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    /// A call begins; it ends when the guard is dropped (with its response body).
    pub fn begin(&self) -> CallGuard {
        self.0.open_calls.fetch_add(1, Ordering::Relaxed);
        self.touch();
        CallGuard(self.clone())
    }

    /// Idle for longer than `limit` with no call in progress.
    fn idle_for(&self, limit: Duration) -> bool {
        let s = &self.0;
        s.open_calls.load(Ordering::Relaxed) == 0
            && s.epoch.elapsed().as_millis() as u64 - s.last_ms.load(Ordering::Relaxed)
                >= limit.as_millis() as u64
    }
}

/// Marks a call in progress on its connection.
#[derive(Debug)]
pub struct CallGuard(Activity);

impl Drop for CallGuard {
    fn drop(&mut self) {
        self.0 .0.open_calls.fetch_sub(1, Ordering::Relaxed);
        self.0.touch();
    }
}

/// A stream socket the server accepts connections on.
pub trait Socket: AsyncRead + AsyncWrite + Unpin + Send + std::fmt::Debug + 'static {
    /// Sets the socket's options once it is accepted.
    fn configure(&self) {}
}

impl Socket for TcpStream {
    fn configure(&self) {
        // TCP_NODELAY: lock-step clients send small messages and wait for the answer;
        // Nagle's algorithm with delayed ACKs would add ~40 ms to every round trip.
        let _ = self.set_nodelay(true);
        let keepalive = socket2::TcpKeepalive::new()
            .with_time(Duration::from_secs(60))
            .with_interval(Duration::from_secs(10));
        let _ = socket2::SockRef::from(self).set_tcp_keepalive(&keepalive);
    }
}

/// A local socket has neither Nagle's algorithm nor keepalive: a peer that stops answering
/// is found by the HTTP/2 pings, a peer that exits closes it.
impl Socket for UnixStream {}

/// An accepted connection under the limits.
pub struct Conn<S> {
    io: S,
    activity: Activity,
    limits: ConnLimits,
    spoke: bool,
    check: Pin<Box<Sleep>>,
    /// Resolves when the server begins to shut down (polled until then only: a finished
    /// async block must not be polled again).
    down: Pin<Box<dyn Future<Output = ()> + Send>>,
    shutting_down: bool,
    /// Set at the first `poll_shutdown`: until then, what the peer still sends is read and
    /// dropped (see [`LINGER`]).
    linger: Option<Pin<Box<Sleep>>>,
    _permit: OwnedSemaphorePermit,
}

/// How long a connection must have been without a call before shutdown closes it outright.
/// A call ends when hyper drops its response body, which can be before the last bytes have
/// left the connection's buffer: closing it then would lose the answer of a call that
/// finished during the grace period (the client saw UNAVAILABLE instead).
pub const SHUTDOWN_SETTLE: Duration = Duration::from_millis(200);

/// How long a closing connection goes on reading (and dropping) what its peer still sends
/// (window updates, pings) after its own last bytes, until the peer closes too. A socket
/// closed with unread bytes is reset, not closed, and a reset makes the peer drop the data
/// it has received but not yet read: the end of the last answer.
pub const LINGER: Duration = Duration::from_secs(1);

impl<S: std::fmt::Debug> std::fmt::Debug for Conn<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Conn")
            .field("io", &self.io)
            .field("spoke", &self.spoke)
            .finish_non_exhaustive()
    }
}

impl<S> Conn<S> {
    /// Err(TimedOut) when the connection is to be closed; otherwise re-arms the timer.
    fn poll_timeout(&mut self, cx: &mut Context<'_>) -> io::Result<()> {
        if !self.shutting_down && self.down.as_mut().poll(cx).is_ready() {
            self.shutting_down = true;
            self.check
                .as_mut()
                .reset(tokio::time::Instant::now() + SHUTDOWN_SETTLE);
        }
        // A socket that never spoke HTTP/2 has nothing to finish.
        if self.shutting_down && (!self.spoke || self.activity.idle_for(SHUTDOWN_SETTLE)) {
            return Err(io::Error::new(
                io::ErrorKind::ConnectionAborted,
                "the server is shutting down",
            ));
        }
        while self.check.as_mut().poll(cx).is_ready() {
            if !self.spoke {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "no HTTP/2 preface within the handshake timeout",
                ));
            }
            if self.activity.idle_for(self.limits.idle_timeout) {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "idle connection closed",
                ));
            }
            // Look again in a tenth of the idle timeout (at least a second); shutting down,
            // as soon as the connection may have settled.
            let next = if self.shutting_down {
                SHUTDOWN_SETTLE
            } else {
                (self.limits.idle_timeout / 10).max(Duration::from_secs(1))
            };
            self.check
                .as_mut()
                .reset(tokio::time::Instant::now() + next);
        }
        Ok(())
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for Conn<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            Poll::Ready(Ok(())) => {
                if buf.filled().len() > before && !self.spoke {
                    self.spoke = true;
                    self.activity.touch();
                    let next = (self.limits.idle_timeout / 10).max(Duration::from_secs(1));
                    self.check
                        .as_mut()
                        .reset(tokio::time::Instant::now() + next);
                }
                Poll::Ready(Ok(()))
            }
            Poll::Pending => match self.poll_timeout(cx) {
                Ok(()) => Poll::Pending,
                Err(e) => Poll::Ready(Err(e)),
            },
            other => other,
        }
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin> AsyncWrite for Conn<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        if self.linger.is_none() {
            std::task::ready!(Pin::new(&mut self.io).poll_shutdown(cx))?;
            self.linger = Some(Box::pin(tokio::time::sleep(LINGER)));
        }
        // Our side is shut (FIN sent); read until the peer's EOF, an error, or LINGER.
        let mut scratch = [0u8; 4096];
        loop {
            let mut buf = ReadBuf::new(&mut scratch);
            match Pin::new(&mut self.io).poll_read(cx, &mut buf) {
                Poll::Ready(Ok(())) if !buf.filled().is_empty() => continue,
                Poll::Ready(_) => return Poll::Ready(Ok(())),
                Poll::Pending => {
                    let linger = self.linger.as_mut().expect("set above");
                    return match linger.as_mut().poll(cx) {
                        Poll::Ready(()) => Poll::Ready(Ok(())),
                        Poll::Pending => Poll::Pending,
                    };
                }
            }
        }
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

impl<S> tonic::transport::server::Connected for Conn<S> {
    type ConnectInfo = Activity;
    fn connect_info(&self) -> Activity {
        self.activity.clone()
    }
}

/// The connections `accepted` (a listener's stream of sockets), within `limits`.
pub fn incoming<S: Socket>(
    accepted: impl Stream<Item = io::Result<S>>,
    limits: ConnLimits,
    shutdown: tokio::sync::watch::Receiver<bool>,
) -> impl Stream<Item = io::Result<Conn<S>>> {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    accepted.filter_map(move |accepted| {
        let io = match accepted {
            Ok(io) => io,
            // A failed accept (e.g. the peer reset first) is not the server's failure.
            Err(e) => {
                tracing::debug!(error = %e, "accept failed");
                return None;
            }
        };
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            tracing::warn!(
                max_connections = limits.max_connections,
                "connection refused: max_connections are open"
            );
            return None; // dropping the stream closes it
        };
        io.configure();
        let check = Box::pin(tokio::time::sleep(limits.handshake_timeout));
        let mut rx = shutdown.clone();
        let down = Box::pin(async move {
            let _ = rx.wait_for(|&d| d).await;
        });
        Some(Ok(Conn {
            io,
            activity: Activity::new(),
            limits,
            spoke: false,
            check,
            down,
            shutting_down: false,
            linger: None,
            _permit: permit,
        }))
    })
}
