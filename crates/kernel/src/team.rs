//! Helper threads that share out the matrix products of a single window.
//!
//! A batch-1 forward is ~160 products of 10-200 µs each with a little single-threaded work
//! between them. Shared out through rayon, a product waited for workers that had gone to sleep
//! in those gaps (measured: ~15 % of the CPU in the scheduler, and two threads barely faster
//! than one). These helpers spin for a while after each product, so the next one starts at
//! once, and park on a condition variable when the stream pauses (a live node between windows).
//! Parts are claimed, not assigned: the caller runs whatever no helper has started, so a helper
//! that the OS has not scheduled yet (a busy node) delays nothing.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, OnceLock, TryLockError};
use std::time::{Duration, Instant};

/// How long an idle helper spins before it parks: longer than the gaps between the products of
/// one window, far shorter than the gap between windows of a 20 Hz stream.
const SPIN: Duration = Duration::from_micros(200);

/// The job being run.
#[derive(Clone, Copy)]
struct Job {
    generation: u32,
    /// Borrowed from the caller of [`Team::run`], which waits for every claimed part before
    /// returning; a part can only be claimed while its job's generation is current.
    f: *const (dyn Fn(usize) + Sync),
    parts: usize,
}

struct Shared {
    /// Set under this lock; cleared once every part has run.
    job: Mutex<Option<Job>>,
    woken: Condvar,
    /// Helpers parked on `woken` (changed under `job`'s lock): no wake-up call when none is.
    parked: AtomicUsize,
    /// The current job's generation (high 32 bits) and its next unclaimed part (low 32).
    claim: AtomicU64,
    /// Parts of the current job finished.
    done: AtomicUsize,
    panicked: AtomicBool,
}

// SAFETY: the job's closure is `Sync` and outlives every run of it (see `Job::f`).
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

impl Shared {
    /// Claims the next part of job `generation`, if it is current and has one left.
    fn claim(&self, generation: u32, parts: usize) -> Option<usize> {
        let mut v = self.claim.load(Ordering::Acquire);
        loop {
            let part = (v & u64::from(u32::MAX)) as usize;
            if (v >> 32) as u32 != generation || part >= parts {
                return None;
            }
            match self
                .claim
                .compare_exchange_weak(v, v + 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(part),
                Err(now) => v = now,
            }
        }
    }

    fn generation(&self) -> u32 {
        (self.claim.load(Ordering::Acquire) >> 32) as u32
    }

    /// Runs parts of `job` until none is left unclaimed.
    fn work(&self, job: Job) {
        while let Some(part) = self.claim(job.generation, job.parts) {
            // SAFETY: the part was claimed while its job was current, so `Team::run` is still
            // waiting for it and the closure is alive.
            let f = unsafe { &*job.f };
            if catch_unwind(AssertUnwindSafe(|| f(part))).is_err() {
                self.panicked.store(true, Ordering::Relaxed);
            }
            self.done.fetch_add(1, Ordering::Release);
        }
    }
}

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
            claim: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
        }));
        let helpers = (0..helpers)
            .take_while(|&i| {
                std::thread::Builder::new()
                    .name(format!("product-{i}"))
                    .spawn(move || help(shared))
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

    /// Runs `f(0)..f(parts - 1)` on the calling thread and the helpers, and returns when all
    /// are done. A team busy with another caller's job leaves all parts to the calling thread.
    pub fn run(&self, parts: usize, f: &(dyn Fn(usize) + Sync)) {
        let guard = match self.busy.try_lock() {
            Ok(g) => Some(g),
            // A part panicked in an earlier job; the team itself is sound.
            Err(TryLockError::Poisoned(e)) => Some(e.into_inner()),
            Err(TryLockError::WouldBlock) => None,
        };
        if guard.is_none() || parts < 2 || self.helpers == 0 {
            (0..parts).for_each(f);
            return;
        }
        let shared = self.shared;
        // SAFETY of the lifetime: this call returns only once every claimed part is done, and
        // no part can be claimed after that (the generation moves on with the next job).
        let f: *const (dyn Fn(usize) + Sync) = unsafe { std::mem::transmute(f) };
        let job = {
            let mut slot = lock(&shared.job);
            let job = Job {
                generation: shared.generation().wrapping_add(1),
                f,
                parts,
            };
            shared.done.store(0, Ordering::Relaxed);
            shared
                .claim
                .store(u64::from(job.generation) << 32, Ordering::Release);
            *slot = Some(job);
            if shared.parked.load(Ordering::Relaxed) > 0 {
                shared.woken.notify_all();
            }
            job
        };
        shared.work(job);
        let mut spins = 0u32;
        while shared.done.load(Ordering::Acquire) < parts {
            // A helper is finishing a part it claimed; yield if that takes long (it may have
            // been preempted).
            spins += 1;
            if spins < 1 << 12 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        *lock(&shared.job) = None;
        if shared.panicked.swap(false, Ordering::Relaxed) {
            panic!("a part of a shared product panicked");
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // The guarded values stay consistent whatever panicked while one was held.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A helper's loop: wait for a job (spinning, then parked) and work on it.
fn help(shared: &'static Shared) {
    let mut seen = shared.generation();
    loop {
        let since = Instant::now();
        while shared.generation() == seen {
            if since.elapsed() > SPIN {
                let mut job = lock(&shared.job);
                shared.parked.fetch_add(1, Ordering::Relaxed);
                while shared.generation() == seen {
                    job = shared.woken.wait(job).unwrap_or_else(|e| e.into_inner());
                }
                shared.parked.fetch_sub(1, Ordering::Relaxed);
                break;
            }
            std::hint::spin_loop();
        }
        let job = *lock(&shared.job);
        match job {
            Some(job) => {
                seen = job.generation;
                shared.work(job);
            }
            // Finished before this helper looked.
            None => seen = shared.generation(),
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
