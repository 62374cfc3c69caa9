//! Runs a stretch of updates with the pool's other threads polling for work instead of sleeping.
//!
//! Why: an update hands its products and passes to the pool dozens of times, and between two of
//! them the calling thread often works alone for longer than rayon's idle threads spin (33
//! `sched_yield` rounds, tens of µs) before they sleep on a futex. Waking a sleeping thread costs
//! a system call on each side and, in a VM, an interrupt to the other virtual CPU, every time.
//! OpenMP runtimes (PyTorch's peer) spin-wait for milliseconds between parallel regions for the
//! same reason. Here the other threads run a polling loop for the stretch's duration: each takes
//! whatever job the calling thread has queued (`rayon::yield_now`), and offers its core to the OS
//! between polls (`std::thread::yield_now`), so that a loaded machine loses only the polls.
//! Nothing about the arithmetic changes, so neither do the bits.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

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
            while !done.load(Ordering::Acquire) {
                if rayon::yield_now() != Some(rayon::Yield::Executed) {
                    std::thread::yield_now();
                }
            }
        }
    });
    out.into_inner().unwrap().expect("the calling thread ran f")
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
