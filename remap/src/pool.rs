//! A small persistent worker pool: `run` executes one job on `bands` bands (band 0 on the calling
//! thread) and returns when all bands are done. No allocation and no thread spawn per job.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

type Job = &'static (dyn Fn(usize) + Sync);

struct State {
    generation: u64,
    job: Option<Job>,
    bands: usize,
    pending: usize,
    panicked: bool,
    shutdown: bool,
}

struct Shared {
    state: Mutex<State>,
    start: Condvar,
    done: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // User code never runs under the lock, so poisoning cannot leave it inconsistent.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

pub(crate) struct Pool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("threads", &self.size())
            .finish()
    }
}

impl Pool {
    /// A pool of `threads` (the caller plus `threads - 1` workers).
    pub(crate) fn new(threads: usize) -> std::io::Result<Pool> {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                generation: 0,
                job: None,
                bands: 0,
                pending: 0,
                panicked: false,
                shutdown: false,
            }),
            start: Condvar::new(),
            done: Condvar::new(),
        });
        let mut pool = Pool {
            shared,
            workers: Vec::with_capacity(threads.saturating_sub(1)),
        };
        for i in 1..threads {
            let shared = Arc::clone(&pool.shared);
            let handle = std::thread::Builder::new()
                .name(format!("remap-{i}"))
                .spawn(move || worker(&shared, i))?;
            pool.workers.push(handle);
        }
        Ok(pool)
    }

    pub(crate) fn size(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `f(b)` for every band `b < bands` (`bands <= size()`), band 0 on this thread.
    pub(crate) fn run(&self, bands: usize, f: &(dyn Fn(usize) + Sync)) {
        assert!(bands <= self.size(), "more bands than threads");
        if bands <= 1 || self.workers.is_empty() {
            for b in 0..bands {
                f(b);
            }
            return;
        }
        #[allow(unsafe_code)]
        // SAFETY: the reference is only used by workers between the publication below and the
        // moment they decrement `pending`; this function does not return (nor unwind: the
        // caller's band runs under catch_unwind) before `pending` is back to zero, and it clears
        // `job` before returning. So `f` outlives every use, as with a scoped thread.
        let job: Job = unsafe {
            std::mem::transmute::<&(dyn Fn(usize) + Sync), &'static (dyn Fn(usize) + Sync)>(f)
        };
        {
            let mut s = self.shared.lock();
            s.job = Some(job);
            s.bands = bands;
            s.pending = self.workers.len();
            s.panicked = false;
            s.generation = s.generation.wrapping_add(1);
        }
        self.shared.start.notify_all();
        let mine = catch_unwind(AssertUnwindSafe(|| f(0)));
        let panicked = {
            let mut s = self.shared.lock();
            while s.pending > 0 {
                s = self
                    .shared
                    .done
                    .wait(s)
                    .unwrap_or_else(PoisonError::into_inner);
            }
            s.job = None;
            s.panicked
        };
        if let Err(payload) = mine {
            resume_unwind(payload);
        }
        assert!(!panicked, "a remap worker thread panicked");
    }
}

fn worker(shared: &Shared, index: usize) {
    let mut seen = 0u64;
    loop {
        let (job, bands) = {
            let mut s = shared.lock();
            while s.generation == seen && !s.shutdown {
                s = shared.start.wait(s).unwrap_or_else(PoisonError::into_inner);
            }
            if s.shutdown {
                return;
            }
            seen = s.generation;
            (s.job, s.bands)
        };
        let ok = match job {
            Some(job) if index < bands => catch_unwind(AssertUnwindSafe(|| job(index))).is_ok(),
            _ => true,
        };
        let mut s = shared.lock();
        if !ok {
            s.panicked = true;
        }
        s.pending -= 1;
        if s.pending == 0 {
            shared.done.notify_one();
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.shared.lock().shutdown = true;
        self.shared.start.notify_all();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn runs_every_band_and_survives_a_panicking_band() {
        let pool = Pool::new(3).expect("pool");
        let hits = AtomicUsize::new(0);
        for _ in 0..100 {
            pool.run(3, &|b| {
                hits.fetch_add(1 << (8 * b), Ordering::SeqCst);
            });
        }
        assert_eq!(
            hits.load(Ordering::SeqCst),
            100 * (1 + (1 << 8) + (1 << 16))
        );
        let r = catch_unwind(AssertUnwindSafe(|| pool.run(3, &|b| assert_ne!(b, 2))));
        assert!(r.is_err());
        let n = AtomicUsize::new(0);
        pool.run(2, &|_| {
            n.fetch_add(1, Ordering::SeqCst);
        });
        assert_eq!(n.load(Ordering::SeqCst), 2);
    }
}
