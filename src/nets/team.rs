//! Helper threads that share out the matrix products of a single window.
//!
//! A batch-1 forward is ~160 products of 10-200 µs each with a little single-threaded work
//! between them. Shared out through rayon, a product waited for workers that had gone to sleep
//! in those gaps (measured: ~15 % of the CPU in the scheduler, and two threads barely faster
//! than one). These helpers spin for a while after each product, so the next one starts at
//! once, and park on a condition variable when the stream pauses (a live node between windows).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, OnceLock, TryLockError};
use std::time::{Duration, Instant};

/// How long an idle helper spins before it parks: longer than the gaps between the products of
/// one window, far shorter than the gap between windows of a 20 Hz stream.
const SPIN: Duration = Duration::from_micros(200);

/// The job being run: parts `1..parts` go to helpers `0..parts - 1`.
struct Job {
    generation: usize,
    /// Borrowed from the caller of [`Team::run`], which waits for every part before returning.
    f: *const (dyn Fn(usize) + Sync),
    parts: usize,
}

struct Shared {
    /// Set, with `generation` bumped, under this lock; cleared once every part has run.
    job: Mutex<Option<Job>>,
    woken: Condvar,
    /// Helpers parked on `woken` (changed under `job`'s lock): no wake-up call when none is.
    parked: AtomicUsize,
    /// The newest job's generation; a helper runs a part of each job once.
    generation: AtomicUsize,
    /// Helper parts of the current job not finished yet.
    pending: AtomicUsize,
    panicked: AtomicBool,
}

// SAFETY: the job's closure is `Sync` and outlives its run (see `Job::f`).
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

pub struct Team {
    shared: &'static Shared,
    helpers: usize,
    /// One job at a time; a caller that finds the team busy runs its parts itself.
    busy: Mutex<()>,
}

impl Team {
    /// The process's team: one helper fewer than rayon's threads (the caller is the other).
    pub fn global() -> &'static Team {
        static TEAM: OnceLock<Team> = OnceLock::new();
        TEAM.get_or_init(|| Team::new(rayon::current_num_threads().saturating_sub(1)))
    }

    fn new(helpers: usize) -> Team {
        let shared: &'static Shared = Box::leak(Box::new(Shared {
            job: Mutex::new(None),
            woken: Condvar::new(),
            parked: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            pending: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
        }));
        let helpers = (0..helpers)
            .take_while(|&i| {
                // Parts go to helpers by index: stop at the first that cannot start.
                std::thread::Builder::new()
                    .name(format!("product-{i}"))
                    .spawn(move || help(shared, i))
                    .is_ok()
            })
            .count();
        Team {
            shared,
            helpers,
            busy: Mutex::new(()),
        }
    }

    /// Threads a job can use: the helpers and the caller.
    pub fn threads(&self) -> usize {
        self.helpers + 1
    }

    /// Runs `f(0)..f(parts - 1)`, `f(0)` on the calling thread, the others on helpers, and
    /// returns when all are done. Parts beyond the team's threads, or a team busy with another
    /// caller's job, run on the calling thread.
    pub fn run(&self, parts: usize, f: &(dyn Fn(usize) + Sync)) {
        let guard = match self.busy.try_lock() {
            Ok(g) => Some(g),
            // A part panicked in an earlier job; the team itself is sound.
            Err(TryLockError::Poisoned(e)) => Some(e.into_inner()),
            Err(TryLockError::WouldBlock) => None,
        };
        let shared_parts = match guard {
            Some(_) => parts.min(self.threads()),
            None => 1,
        };
        if shared_parts > 1 {
            let shared = self.shared;
            shared.pending.store(shared_parts - 1, Ordering::Relaxed);
            // SAFETY of the lifetime: this call waits below for every helper part to finish
            // before `f` goes out of scope.
            let f: *const (dyn Fn(usize) + Sync) = unsafe { std::mem::transmute(f) };
            {
                let mut job = lock(&shared.job);
                let generation = shared.generation.load(Ordering::Relaxed) + 1;
                *job = Some(Job {
                    generation,
                    f,
                    parts: shared_parts,
                });
                shared.generation.store(generation, Ordering::Release);
                if shared.parked.load(Ordering::Relaxed) > 0 {
                    shared.woken.notify_all();
                }
            }
            // The helpers borrow `f`: wait for them even when this part panics.
            let own = catch_unwind(AssertUnwindSafe(|| f_part(f, 0)));
            while shared.pending.load(Ordering::Acquire) != 0 {
                std::hint::spin_loop();
            }
            *lock(&shared.job) = None;
            if let Err(panic) = own {
                std::panic::resume_unwind(panic);
            }
            if shared.panicked.swap(false, Ordering::Relaxed) {
                panic!("a product's helper thread panicked");
            }
        } else {
            f(0);
        }
        for part in shared_parts..parts {
            f(part);
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // The guarded values stay consistent whatever panicked while one was held.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn f_part(f: *const (dyn Fn(usize) + Sync), part: usize) {
    // SAFETY: `Team::run` keeps the closure alive until every part has run.
    unsafe { (*f)(part) }
}

/// Helper `index`'s loop: wait for a job (spinning, then parked), run its part, report.
fn help(shared: &'static Shared, index: usize) {
    let mut seen = 0;
    loop {
        let since = Instant::now();
        while shared.generation.load(Ordering::Acquire) == seen {
            if since.elapsed() > SPIN {
                let mut job = lock(&shared.job);
                shared.parked.fetch_add(1, Ordering::Relaxed);
                while shared.generation.load(Ordering::Acquire) == seen {
                    job = shared.woken.wait(job).unwrap_or_else(|e| e.into_inner());
                }
                shared.parked.fetch_sub(1, Ordering::Relaxed);
                break;
            }
            std::hint::spin_loop();
        }
        let task = {
            let job = lock(&shared.job);
            match &*job {
                Some(j) if j.generation != seen => {
                    seen = j.generation;
                    (index + 1 < j.parts).then_some(j.f)
                }
                // Finished without this helper (it had no part): wait for the next.
                _ => {
                    seen = shared.generation.load(Ordering::Acquire);
                    None
                }
            }
        };
        if let Some(f) = task {
            if catch_unwind(AssertUnwindSafe(|| f_part(f, index + 1))).is_err() {
                shared.panicked.store(true, Ordering::Relaxed);
            }
            shared.pending.fetch_sub(1, Ordering::Release);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every part of every job runs exactly once, whether the helpers are spinning (jobs back
    /// to back), parked (a pause longer than the spin) or busy with another caller's job.
    #[test]
    fn every_part_runs_once() {
        let team = Team::new(2);
        let counts: Vec<AtomicUsize> = (0..5).map(|_| AtomicUsize::new(0)).collect();
        let job = |parts: usize| {
            team.run(parts, &|p| {
                counts[p].fetch_add(1, Ordering::Relaxed);
            })
        };
        let mut want = [0; 5];
        for round in 0..300 {
            let parts = round % 5 + 1;
            job(parts);
            want[..parts].iter_mut().for_each(|w| *w += 1);
            if round % 100 == 99 {
                std::thread::sleep(SPIN * 5);
            }
        }
        std::thread::scope(|s| {
            for _ in 0..3 {
                s.spawn(|| (0..100).for_each(|_| job(3)));
            }
        });
        want[..3].iter_mut().for_each(|w| *w += 300);
        let got: Vec<usize> = counts.iter().map(|c| c.load(Ordering::Relaxed)).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn a_panic_in_any_part_reaches_the_caller() {
        let team = Team::new(1);
        for failing in [0, 1] {
            let caught = catch_unwind(AssertUnwindSafe(|| {
                team.run(2, &|p| assert_ne!(p, failing, "part {p} fails"));
            }));
            assert!(caught.is_err());
        }
        // The team still works afterwards.
        let ran = AtomicUsize::new(0);
        team.run(2, &|_| {
            ran.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(ran.load(Ordering::Relaxed), 2);
    }
}
