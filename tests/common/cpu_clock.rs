//! The calling thread's CPU time, for benchmarks on a shared, loaded machine: a descheduled
//! bench thread counts for neither side, so ours and the peers are compared on the work they
//! did. Included with `#[path = ".../tests/common/cpu_clock.rs"] mod cpu_clock;` (Linux; libc).
#![allow(dead_code)]

use std::hint::black_box;
use std::time::Duration;

/// CPU time (user and system) of the calling thread.
pub fn thread_cpu() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "CLOCK_THREAD_CPUTIME_ID unavailable");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Runs `f` `iters` times and returns the thread CPU time it took.
pub fn cpu_time<T>(iters: u64, mut f: impl FnMut() -> T) -> Duration {
    let t0 = thread_cpu();
    for _ in 0..iters {
        black_box(f());
    }
    thread_cpu() - t0
}
