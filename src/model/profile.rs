//! Where training time goes: cumulative nanoseconds per kind of work,
//! counted by the engine (on the thread doing the work) and the optimiser,
//! read by `cosma bench train`. Relaxed atomics: one add per kernel call,
//! nothing on the per-element paths.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// The kinds of work that are timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Sparse Laplacian products (Chebyshev basis and its adjoint), with
    /// the unpooling that the decoder's Clenshaw steps fuse into them.
    Laplacian = 0,
    /// Dense products of the convolutions and the linear layers.
    Dense = 1,
    /// Pooling and unpooling node maps on their own.
    Pool = 2,
    /// Adam updates.
    Optimiser = 3,
}

static NANOS: [AtomicU64; 4] = [AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0)];

/// Runs `f`, adding its time to `kind`.
pub fn timed<R>(kind: Kind, f: impl FnOnce() -> R) -> R {
    let t = Instant::now();
    let r = f();
    NANOS[kind as usize].fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
    r
}

/// Seconds spent so far per kind, in [`Kind`] order.
pub fn seconds() -> [f64; 4] {
    std::array::from_fn(|i| NANOS[i].load(Ordering::Relaxed) as f64 * 1e-9)
}

/// Clears the counters.
pub fn reset() {
    NANOS.iter().for_each(|n| n.store(0, Ordering::Relaxed));
}
