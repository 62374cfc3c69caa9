//! Runs a stretch of updates with the pool's other threads polling for work instead of sleeping.
//!
//! Why: an update hands its products and passes to the pool dozens of times, and between two of
//! them the calling thread often works alone for longer than rayon's idle threads spin (33
//! `sched_yield` rounds, tens of µs) before they sleep on a futex. Waking a sleeping thread costs
//! a system call on each side and, in a VM, an interrupt to the other virtual CPU, every time.
//! OpenMP runtimes (PyTorch's peer) spin-wait for milliseconds between parallel regions for the
//! same reason. Here the other threads run a polling loop for the stretch's duration: each takes
//! whatever job the calling thread has queued (`rayon::yield_now`) and offers its core to the OS
//! between polls (`std::thread::yield_now`). After `IDLE_LIMIT` (10 ms) without a job it leaves the
//! rest of the stretch to rayon's sleeping: on a loaded machine, pollers that never leave made
//! an update 1.4–1.7× slower than no polling, likely by taking a job and then being put off
//! their core (docs/PERFORMANCE.md, "Issue #30"; polling slowly after the limit was as slow).
//! Nothing about the arithmetic changes, so neither do the bits.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Runs `f` on the calling thread while the other threads of its rayon pool poll for work; where
/// the caller is not on a pool of two or more threads, just runs `f`.
pub fn with_busy_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let Some(me) = rayon::current_thread_index() else {
        return f();
    };
    if rayon::current_num_threads() < 2 {
        return f();
    }
    let done = AtomicBool::new(false);
    let job = Mutex::new(Some(f));
    let out = Mutex::new(None);
    // `broadcast` gives every thread its own job, so a polling loop can never land on the
    // calling thread (where it would wait for `f`, which it sits above on the stack).
    rayon::broadcast(|ctx| {
        if ctx.index() == me {
            // Set `done` even if `f` panics, so that the pollers end and the panic propagates.
            struct Done<'a>(&'a AtomicBool);
            impl Drop for Done<'_> {
                fn drop(&mut self) {
                    self.0.store(true, Ordering::Release);
                }
            }
            let _done = Done(&done);
            let f = job.lock().unwrap().take().expect("one calling thread");
            *out.lock().unwrap() = Some(f());
        } else {
            poll_until(&done, IDLE_LIMIT);
        }
    });
    out.into_inner().unwrap().expect("the calling thread ran f")
}

/// How long a poller goes on without finding work before it leaves the stretch to rayon's own
/// sleeping: about twice the longest gap between two jobs measured on an idle machine (4.6 ms, a
/// CT-MADDPG update at width 256 and B = 8192, on this project's Zen 3; 0.4 ms at B = 128). On a
/// loaded machine, where the calling thread is often off its core, the pollers so stop after one
/// such gap; a batch whose serial parts run longer, or a pause of the VM, only loses the polling's
/// gain for the rest of the stretch.
const IDLE_LIMIT: Duration = Duration::from_millis(10);

/// Takes the pool's queued jobs until `done`, or until `idle_limit` has passed without one.
/// Returns whether it stopped for the limit.
fn poll_until(done: &AtomicBool, idle_limit: Duration) -> bool {
    let mut last_job = Instant::now();
    while !done.load(Ordering::Acquire) {
        if rayon::yield_now() == Some(rayon::Yield::Executed) {
            last_job = Instant::now();
        } else if last_job.elapsed() > idle_limit {
            return true;
        } else {
            std::thread::yield_now();
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn runs_f_on_the_calling_thread_and_shares_its_jobs() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            let me = rayon::current_thread_index();
            let (idx, sum) = with_busy_pool(|| {
                let s: u64 = (0..100_000u64).into_par_iter().map(|i| i * i).sum();
                (rayon::current_thread_index(), s)
            });
            assert_eq!(idx, me);
            // A job queued while the calling thread is busy is taken by another thread.
            let other = with_busy_pool(|| {
                let taken = AtomicBool::new(false);
                let ((), there) = rayon::join(
                    || {
                        let t = std::time::Instant::now();
                        while !taken.load(Ordering::Acquire) {
                            assert!(t.elapsed().as_secs() < 30, "no thread took the job");
                            std::hint::spin_loop();
                        }
                    },
                    || {
                        taken.store(true, Ordering::Release);
                        rayon::current_thread_index()
                    },
                );
                there
            });
            assert_ne!(other, me);
            assert_eq!(sum, (0..100_000u64).map(|i| i * i).sum::<u64>());
            // Twice in a row, and nested: the pollers of the first have ended.
            let n = with_busy_pool(|| with_busy_pool(|| 7));
            assert_eq!(n, 7);
        });
        // Off any pool, and on a pool of one: f just runs.
        assert_eq!(with_busy_pool(|| 3), 3);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        assert_eq!(one.install(|| with_busy_pool(|| 4)), 4);
    }

    /// A poller ends when told, and on its own after the idle limit (where the calling thread
    /// works alone for long, or is off its core on a loaded machine); the pool goes on working.
    #[test]
    fn a_poller_ends_when_done_or_after_the_idle_limit() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let done = AtomicBool::new(true);
        assert!(!pool.install(|| poll_until(&done, Duration::from_secs(60))));
        let done = AtomicBool::new(false);
        let t = Instant::now();
        assert!(pool.install(|| poll_until(&done, Duration::from_millis(20))));
        assert!(t.elapsed() >= Duration::from_millis(20));
        // A stretch whose caller sleeps past the limit: the poller leaves, and the job queued
        // afterwards is still taken by the other thread (woken the usual way).
        let other = pool.install(|| {
            with_busy_pool(|| {
                std::thread::sleep(IDLE_LIMIT * 3);
                let taken = AtomicBool::new(false);
                rayon::join(
                    || {
                        let t = Instant::now();
                        while !taken.load(Ordering::Acquire) {
                            assert!(t.elapsed().as_secs() < 30, "no thread took the job");
                            std::hint::spin_loop();
                        }
                        rayon::current_thread_index()
                    },
                    || {
                        taken.store(true, Ordering::Release);
                        rayon::current_thread_index()
                    },
                )
            })
        });
        assert_ne!(other.0, other.1);
    }

    #[test]
    fn a_panic_in_f_ends_the_pollers_and_reaches_the_caller() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let r = pool.install(|| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                with_busy_pool(|| -> u32 { panic!("boom") })
            }))
        });
        assert!(r.is_err());
        // The pool still works afterwards: no poller was left behind.
        assert_eq!(pool.install(|| with_busy_pool(|| 5)), 5);
    }
}
