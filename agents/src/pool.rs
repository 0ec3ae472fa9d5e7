//! A small persistent thread pool for the network's products: the caller
//! and `threads - 1` workers take the blocks of one job from a shared
//! counter.
//!
//! Why not rayon: a product of the network takes 0.2-0.8 ms, and rayon's
//! sleeping workers wake too late for it (measured here: a 4-block product
//! on a 2-thread rayon pool ran all 4 blocks on one thread, 1.1-1.5 ms).
//! These workers spin for [`SPIN`] after a job, so that the next product of
//! a gradient step finds them awake, then park until the next job.
//!
//! Which thread runs a block never changes what the block computes, so
//! results are the same with any number of threads.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering::SeqCst};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// How long an idle worker spins before it parks.
const SPIN: Duration = Duration::from_millis(2);

/// One job: `f(i)` for every block `i < n`.
struct Job<'a> {
    f: &'a (dyn Fn(usize) + Sync),
    n: usize,
}

#[derive(Default)]
struct Shared {
    /// Bumped for every job: what wakes the workers.
    epoch: AtomicU64,
    /// The current job (on its caller's stack), null between jobs.
    job: AtomicPtr<()>,
    /// The next block to take, and the blocks done, of the current job.
    next: AtomicUsize,
    done: AtomicUsize,
    /// Workers holding the current job's pointer.
    active: AtomicUsize,
    /// A block panicked.
    panicked: AtomicBool,
    /// Workers parked, and their bed.
    sleepers: AtomicUsize,
    bed: Mutex<()>,
    wake: Condvar,
    stop: AtomicBool,
}

/// The pool: `threads - 1` workers beside the calling thread.
pub struct Pool {
    shared: Arc<Shared>,
    /// One job at a time; a caller that finds the pool busy runs its job
    /// alone.
    busy: AtomicBool,
    workers: Vec<std::thread::JoinHandle<()>>,
}

impl Pool {
    /// A pool of `threads` (the caller included); `threads >= 2`.
    pub fn new(threads: usize) -> std::io::Result<Self> {
        let shared = Arc::new(Shared::default());
        let mut workers = Vec::new();
        for i in 1..threads {
            let s = Arc::clone(&shared);
            workers.push(
                std::thread::Builder::new()
                    .name(format!("auditrl-{i}"))
                    .spawn(move || worker(&s))?,
            );
        }
        Ok(Self {
            shared,
            busy: AtomicBool::new(false),
            workers,
        })
    }

    /// Runs `f(i)` for every `i` in `0..n`, on the caller and the workers;
    /// returns when all are done.
    pub fn run(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        if n < 2
            || self
                .busy
                .compare_exchange(false, true, SeqCst, SeqCst)
                .is_err()
        {
            (0..n).for_each(f);
            return;
        }
        let s = &*self.shared;
        let job = Job { f, n };
        s.next.store(0, SeqCst);
        s.done.store(0, SeqCst);
        s.panicked.store(false, SeqCst);
        s.job.store(&job as *const Job as *mut (), SeqCst);
        s.epoch.fetch_add(1, SeqCst);
        if s.sleepers.load(SeqCst) > 0 {
            let _bed = s.bed.lock().unwrap_or_else(|e| e.into_inner());
            s.wake.notify_all();
        }
        let mine = catch_unwind(AssertUnwindSafe(|| take_blocks(s, &job)));
        while s.done.load(SeqCst) < n {
            std::hint::spin_loop();
        }
        // No worker may still hold the job when this frame ends.
        s.job.store(std::ptr::null_mut(), SeqCst);
        while s.active.load(SeqCst) > 0 {
            std::hint::spin_loop();
        }
        let panicked = s.panicked.load(SeqCst);
        self.busy.store(false, SeqCst);
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
        assert!(!panicked, "a block of a parallel job panicked");
    }
}

/// Takes blocks of `job` until none are left; a block that panics still
/// counts as done (the caller then panics).
fn take_blocks(s: &Shared, job: &Job) {
    loop {
        let i = s.next.fetch_add(1, SeqCst);
        if i >= job.n {
            return;
        }
        let r = catch_unwind(AssertUnwindSafe(|| (job.f)(i)));
        if r.is_err() {
            s.panicked.store(true, SeqCst);
        }
        s.done.fetch_add(1, SeqCst);
    }
}

fn worker(s: &Shared) {
    let mut seen = 0u64;
    loop {
        // Wait for a new job: spin, then park.
        let idle = Instant::now();
        let mut spins = 0u32;
        loop {
            if s.stop.load(SeqCst) {
                return;
            }
            let e = s.epoch.load(SeqCst);
            if e != seen {
                seen = e;
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(256) || idle.elapsed() < SPIN {
                std::hint::spin_loop();
                continue;
            }
            let mut bed = s.bed.lock().unwrap_or_else(|e| e.into_inner());
            s.sleepers.fetch_add(1, SeqCst);
            while s.epoch.load(SeqCst) == seen && !s.stop.load(SeqCst) {
                bed = s.wake.wait(bed).unwrap_or_else(|e| e.into_inner());
            }
            s.sleepers.fetch_sub(1, SeqCst);
        }
        s.active.fetch_add(1, SeqCst);
        let p = s.job.load(SeqCst) as *const Job;
        if !p.is_null() {
            // SAFETY: the job's caller waits for `active` to reach 0 after
            // clearing `job`, so the job outlives this use.
            take_blocks(s, unsafe { &*p });
        }
        s.active.fetch_sub(1, SeqCst);
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.shared.stop.store(true, SeqCst);
        {
            let _bed = self.shared.bed.lock().unwrap_or_else(|e| e.into_inner());
            self.shared.wake.notify_all();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_block_runs_once_on_any_pool() {
        for threads in [2, 3] {
            let pool = Pool::new(threads).unwrap();
            for n in [0, 1, 2, 7, 64] {
                let hits: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                pool.run(n, &|i| {
                    hits[i].fetch_add(1, SeqCst);
                });
                assert!(
                    hits.iter().all(|h| h.load(SeqCst) == 1),
                    "{threads} threads, {n} blocks"
                );
            }
            // After the workers park, a job still runs.
            std::thread::sleep(SPIN * 3);
            let count = AtomicUsize::new(0);
            pool.run(5, &|_| {
                count.fetch_add(1, SeqCst);
            });
            assert_eq!(count.load(SeqCst), 5);
        }
    }

    #[test]
    fn two_callers_at_once_both_finish() {
        let pool = Pool::new(2).unwrap();
        let total = AtomicUsize::new(0);
        std::thread::scope(|sc| {
            for _ in 0..2 {
                sc.spawn(|| {
                    for _ in 0..200 {
                        pool.run(4, &|_| {
                            total.fetch_add(1, SeqCst);
                        });
                    }
                });
            }
        });
        assert_eq!(total.load(SeqCst), 2 * 200 * 4);
    }

    #[test]
    fn a_panicking_block_panics_the_caller_and_the_pool_goes_on() {
        let pool = Pool::new(2).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| {
            pool.run(4, &|i| assert!(i != 2, "block 2"));
        }));
        assert!(r.is_err());
        let count = AtomicUsize::new(0);
        pool.run(3, &|_| {
            count.fetch_add(1, SeqCst);
        });
        assert_eq!(count.load(SeqCst), 3);
    }
}
