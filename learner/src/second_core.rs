//! The learner's second core: one persistent worker thread that runs half of
//! an update's independent work (the second critic, the second policy
//! forward) while the calling thread runs the other half.
//!
//! Spawning a scoped thread for each of an update's three two-core sections
//! cost ~100–125 µs apiece here (2-vCPU EPYC): ~300 µs of a ~2.5 ms update at
//! 64-64, more than the optimiser step. A parked worker is woken instead.
//! The worker is a one-thread rayon pool, because its scopes let the second
//! half borrow the update's buffers without `unsafe`; the first half runs on
//! the calling thread so its caches stay warm and a learner that turns the
//! second core off ([`crate::cql::CqlConfig::parallel_critics`]) never
//! creates the thread.
//!
//! # Layout
//! - [`SecondCore`] — the lazily created worker and [`SecondCore::join`].

use std::sync::OnceLock;

/// A lazily started one-thread pool; a clone starts its own when first used.
#[derive(Default)]
pub struct SecondCore {
    pool: OnceLock<Option<rayon::ThreadPool>>,
}

impl SecondCore {
    /// `(first(), second())`, with `second` on the worker thread when
    /// `parallel` (in the calling thread's GEMM precision) and `first` on the
    /// calling thread; the results are the same either way. If the worker
    /// cannot be started (the OS refuses a thread) both run here, in order,
    /// and a warning says so once.
    pub fn join<A: Send, B: Send>(
        &self,
        parallel: bool,
        first: impl FnOnce() -> A + Send,
        second: impl FnOnce() -> B + Send,
    ) -> (A, B) {
        let pool = if parallel { self.pool() } else { None };
        let Some(pool) = pool else {
            let a = first();
            return (a, second());
        };
        let precision = stride_policy::gemm::Precision::current();
        let mut b = None;
        let a = pool.in_place_scope(|scope| {
            scope.spawn(|_| b = Some(precision.run(second)));
            first()
        });
        // `in_place_scope` returns only after the spawned half has finished
        // (it re-raises that half's panic here).
        (a, b.expect("the scope ran the second half"))
    }

    fn pool(&self) -> Option<&rayon::ThreadPool> {
        self.pool
            .get_or_init(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .thread_name(|_| "stride-learner-core2".to_owned())
                    .build()
                    .inspect_err(|error| {
                        tracing::warn!(%error, "could not start the learner's second-core worker; both halves run on one thread");
                    })
                    .ok()
            })
            .as_ref()
    }
}

impl Clone for SecondCore {
    /// A copy of a learner gets a worker of its own (started on first use).
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for SecondCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let started = matches!(self.pool.get(), Some(Some(_)));
        f.debug_struct("SecondCore").field("started", &started).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::SecondCore;

    #[test]
    fn both_halves_run_and_return_in_order_either_way() {
        let core = SecondCore::default();
        let mut left = vec![0u32; 4];
        let mut right = vec![0u32; 4];
        for parallel in [false, true, true] {
            let (a, b) = core.join(
                parallel,
                || {
                    left.iter_mut().for_each(|v| *v += 1);
                    std::thread::current().name().map(str::to_owned)
                },
                || {
                    right.iter_mut().for_each(|v| *v += 2);
                    std::thread::current().name().map(str::to_owned)
                },
            );
            assert_ne!(a.as_deref(), Some("stride-learner-core2"), "the first half stays on the caller");
            assert_eq!(b.as_deref() == Some("stride-learner-core2"), parallel, "the second half's thread: {b:?}");
        }
        assert_eq!(left, [3; 4]);
        assert_eq!(right, [6; 4]);
    }

    #[test]
    fn no_worker_is_started_while_parallel_is_off() {
        let core = SecondCore::default();
        let _ = core.join(false, || 1, || 2);
        assert_eq!(format!("{core:?}"), "SecondCore { started: false }");
        let _ = core.join(true, || 1, || 2);
        assert_eq!(format!("{core:?}"), "SecondCore { started: true }");
        assert_eq!(format!("{:?}", core.clone()), "SecondCore { started: false }");
    }

    #[test]
    #[should_panic(expected = "second half failed")]
    fn a_panic_in_the_second_half_reaches_the_caller() {
        let core = SecondCore::default();
        let _ = core.join(true, || 1, || -> i32 { panic!("second half failed") });
    }
}
