//! What one API connection may cost: the socket wrapped so that a write
//! the peer does not take within the write timeout fails (a client that
//! stops reading is dropped and its permit freed), and the bookkeeping
//! that tells when a kept-alive connection idles between requests.
//!
//! hyper knows neither: its HTTP/1 server only bounds the time to read a
//! request head.

use hyper::body::{Body, Frame, SizeHint};
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::Notify;
use tokio::time::{Instant, Sleep};

/// What a connection is doing, as its socket and its requests report it.
/// A connection is idle from its opening, or from the end of an answer,
/// until the first byte of the next request arrives.
pub(super) struct Activity {
    opened: Instant,
    /// Requests whose answer has not been sent whole yet (0 or 1: HTTP/1
    /// serves one at a time).
    busy: AtomicUsize,
    /// Milliseconds from `opened` to the moment the connection last became
    /// idle.
    idle_since_ms: AtomicU64,
    /// A byte of a request arrived since the connection became idle: the
    /// header timeout governs it now, not the idle timeout.
    head_started: AtomicBool,
    /// The last write found the socket full; the write timeout governs it.
    write_stalled: AtomicBool,
    /// Woken when `busy` changes.
    changed: Notify,
}

impl Activity {
    pub(super) fn new() -> Arc<Self> {
        Arc::new(Self {
            opened: Instant::now(),
            busy: AtomicUsize::new(0),
            idle_since_ms: AtomicU64::new(0),
            head_started: AtomicBool::new(false),
            write_stalled: AtomicBool::new(false),
            changed: Notify::new(),
        })
    }

    /// A request is being served until the returned guard is dropped (with
    /// the answer's body, see [`Tracked`]).
    pub(super) fn begin(self: &Arc<Self>) -> Busy {
        self.busy.fetch_add(1, Ordering::SeqCst);
        self.changed.notify_one();
        Busy(self.clone())
    }

    /// Resolves once the connection has been idle for `limit`.
    pub(super) async fn idle_for(&self, limit: Duration) {
        loop {
            if self.busy.load(Ordering::SeqCst) > 0 || self.head_started.load(Ordering::SeqCst) {
                // `notify_one` keeps a permit when nobody waits: a change
                // between the load and this wait is not missed.
                self.changed.notified().await;
                continue;
            }
            let since = self.opened + Duration::from_millis(self.idle_since_ms.load(Ordering::SeqCst));
            let deadline = since + limit;
            if Instant::now() >= deadline {
                if !self.write_stalled.load(Ordering::SeqCst) {
                    return;
                }
                // The end of the last answer is still waiting for the
                // socket: that is the write timeout's to judge.
                tokio::time::sleep(limit).await;
                continue;
            }
            tokio::select! {
                _ = tokio::time::sleep_until(deadline) => {}
                _ = self.changed.notified() => {}
            }
        }
    }

    fn read(&self) {
        if self.busy.load(Ordering::SeqCst) == 0 {
            self.head_started.store(true, Ordering::SeqCst);
            // Out of the wait on `changed`, which would otherwise sleep to
            // a deadline that no longer applies.
            self.changed.notify_one();
        }
    }
}

/// Holds a connection busy; dropping it makes the connection idle again.
pub(super) struct Busy(Arc<Activity>);

impl Drop for Busy {
    fn drop(&mut self) {
        let a = &self.0;
        let now = u64::try_from(a.opened.elapsed().as_millis()).unwrap_or(u64::MAX);
        a.idle_since_ms.store(now, Ordering::SeqCst);
        a.head_started.store(false, Ordering::SeqCst);
        a.busy.fetch_sub(1, Ordering::SeqCst);
        a.changed.notify_one();
    }
}

/// An answer's body that keeps its connection [`Busy`] until hyper drops
/// it, which it does once the last frame is taken: a stream (the alert
/// stream) keeps the connection busy for as long as it lasts.
pub(super) struct Tracked<B> {
    pub(super) body: B,
    pub(super) _busy: Busy,
}

impl<B: Body + Unpin> Body for Tracked<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<B::Data>, B::Error>>> {
        Pin::new(&mut self.get_mut().body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

/// A TCP stream whose writes fail with `TimedOut` once the peer has taken
/// no byte for the write timeout (the kernel's send buffer stayed full),
/// and which reports reads to the connection's [`Activity`].
pub(super) struct Guarded {
    stream: TcpStream,
    write_timeout: Duration,
    /// Running while a write waits for room in the socket; cleared by any
    /// progress.
    stall: Option<Pin<Box<Sleep>>>,
    activity: Arc<Activity>,
}

impl Guarded {
    pub(super) fn new(stream: TcpStream, write_timeout: Duration, activity: Arc<Activity>) -> Self {
        Self { stream, write_timeout, stall: None, activity }
    }

    /// Passes on a write-side result; on `Pending` runs the stall timer and
    /// turns its expiry into an error.
    fn judge<T>(&mut self, polled: Poll<io::Result<T>>, cx: &mut Context<'_>) -> Poll<io::Result<T>> {
        match polled {
            Poll::Ready(r) => {
                self.stall = None;
                self.activity.write_stalled.store(false, Ordering::SeqCst);
                Poll::Ready(r)
            }
            Poll::Pending => {
                self.activity.write_stalled.store(true, Ordering::SeqCst);
                let timeout = self.write_timeout;
                let stall = self.stall.get_or_insert_with(|| Box::pin(tokio::time::sleep(timeout)));
                match stall.as_mut().poll(cx) {
                    Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!("the client took no byte of the answer for {} ms", timeout.as_millis()),
                    ))),
                    Poll::Pending => Poll::Pending,
                }
            }
        }
    }
}

impl AsyncRead for Guarded {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let polled = Pin::new(&mut this.stream).poll_read(cx, buf);
        if matches!(polled, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            this.activity.read();
        }
        polled
    }
}

impl AsyncWrite for Guarded {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, data: &[u8]) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.stream).poll_write(cx, data);
        this.judge(polled, cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.stream).poll_write_vectored(cx, bufs);
        this.judge(polled, cx)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.stream).poll_flush(cx);
        this.judge(polled, cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.stream).poll_shutdown(cx);
        this.judge(polled, cx)
    }
}
