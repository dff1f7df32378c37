//! Running independent cells at the same time.
//!
//! Every training and evaluation of a cell is sequential and seeded by the cell alone, so a
//! cell's numbers do not depend on which thread runs it, when, or what runs beside it; a
//! fixed pool of worker threads can therefore train several cells at once (on a 2-core
//! machine two single-threaded trainings take about the wall time of one). This module only
//! decides the order and the thread: it is left out of the cells' code-version keys
//! (`cargo xtask code-versions`), and `tests/runner.rs` checks that one and three workers
//! give bit-identical results.
//!
//! Idle workers do not lend themselves to the remaining cells' matrix products: faer splits
//! the inner dimension of large matrix–vector products over threads, so a product's last
//! bits would depend on when a cell's neighbours finished.
//!
//! ```
//! use smg_experiments::schedule::for_each_by_priority;
//!
//! let mut items = vec![1u64, 5, 3, 4];
//! // Largest first on two threads; each item is visited exactly once.
//! for_each_by_priority(&mut items, 2, |&x| x, |x| *x *= 10);
//! assert_eq!(items, [10, 50, 30, 40]);
//! ```

use std::cmp::Reverse;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

use crate::registry::{ModelKind, ModelSpec};

/// At most this many workers by default: a paper-size cell holds up to ≈ 2 GiB while it
/// trains, so one per core on a many-core machine could exhaust its memory. `--jobs` sets
/// any count.
pub const DEFAULT_MAX_WORKERS: usize = 8;

/// Memory assumed for one training cell, MiB: the most a paper-size cell was measured to hold
/// (≈ 2 GiB; the LSTM baseline peaks at 1.4 GiB, an NRI cell at 0.6–2 GiB). Smaller profiles
/// need far less, so this errs on the safe side.
pub const CELL_MEMORY_MIB: u64 = 2048;

/// How many cells run at once, and why when it is not simply what was asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorkerPlan {
    /// Worker threads (≥ 1).
    pub count: usize,
    /// A line for the user when memory limited the default, or when an explicit `--jobs` may
    /// need more memory than is available.
    pub note: Option<String>,
}

/// The worker count for a requested job count on a machine with `cores` cores and
/// `available_mib` of memory available to new work (`None`: unknown, not limited).
///
/// `Some(jobs)` is taken as given, with a note if `jobs` cells of [`CELL_MEMORY_MIB`] may not
/// fit (a cell killed for memory loses its unfinished epoch and resumes on the next run).
/// `None` is one worker per core, at most [`DEFAULT_MAX_WORKERS`], and at most as many as
/// the available memory holds (at least one).
pub fn plan_workers(
    jobs: Option<NonZeroUsize>,
    cores: usize,
    available_mib: Option<u64>,
) -> WorkerPlan {
    let fits = available_mib.map(|m| usize::try_from(m / CELL_MEMORY_MIB).unwrap_or(usize::MAX));
    match jobs {
        Some(n) => {
            let n = n.get();
            let note = match (fits, available_mib) {
                (Some(f), Some(m)) if n > f => Some(format!(
                    "--jobs {n}: {n} cells may need up to {} MiB (≈ {CELL_MEMORY_MIB} MiB each at \
                     paper size), {m} MiB is available; if the run runs out of memory it ends, and \
                     the next run resumes every cell from its last finished epoch",
                    (n as u64).saturating_mul(CELL_MEMORY_MIB)
                )),
                _ => None,
            };
            WorkerPlan { count: n, note }
        }
        None => {
            let by_cores = cores.clamp(1, DEFAULT_MAX_WORKERS);
            match (fits, available_mib) {
                (Some(f), Some(m)) if f.max(1) < by_cores => WorkerPlan {
                    count: f.max(1),
                    note: Some(format!(
                        "{} cell(s) at a time, not {by_cores}: {m} MiB of memory is available, \
                         ≈ {CELL_MEMORY_MIB} MiB per cell at paper size (--jobs sets the count)",
                        f.max(1)
                    )),
                },
                _ => WorkerPlan {
                    count: by_cores,
                    note: None,
                },
            }
        }
    }
}

/// [`plan_workers`] on this machine: its available parallelism (1 if unreadable) and
/// [`available_memory_mib`].
pub fn workers_here(jobs: Option<NonZeroUsize>) -> WorkerPlan {
    let cores = std::thread::available_parallelism().map_or(1, NonZeroUsize::get);
    plan_workers(jobs, cores, available_memory_mib())
}

/// The number of worker threads for a requested job count: `jobs`, or one per available core
/// (at most [`DEFAULT_MAX_WORKERS`], and no more than the available memory holds) when
/// `None`. See [`plan_workers`].
pub fn workers(jobs: Option<NonZeroUsize>) -> usize {
    workers_here(jobs).count
}

/// Memory available to new work, MiB: [`smg_data::memory::available_mib`] (`MemAvailable`, or
/// the cgroup's headroom if less). `None` where neither can be read.
pub fn available_memory_mib() -> Option<u64> {
    smg_data::memory::available_mib()
}

/// Calls `f` exactly once on every element of `items`, on `workers` threads (the calling
/// thread alone when `workers ≤ 1`). Elements are started in order of decreasing
/// `priority` (ties in slice order), each thread taking the next unstarted one when it
/// finishes its last.
///
/// A panic in `f` propagates to the caller: once it unwinds, the other threads finish their
/// current element and start no new one.
pub fn for_each_by_priority<T, P, F>(items: &mut [T], workers: usize, priority: P, f: F)
where
    T: Send,
    P: Fn(&T) -> u64,
    F: Fn(&mut T) + Sync,
{
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by_key(|&i| Reverse(priority(&items[i])));
    let spawned = workers.min(items.len());
    if spawned <= 1 {
        for i in order {
            f(&mut items[i]);
        }
        return;
    }
    let slots: Vec<Mutex<&mut T>> = items.iter_mut().map(Mutex::new).collect();
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        for _ in 0..spawned {
            scope.spawn(|| {
                // Tells the other workers to stop if `f` panics on this one.
                let _guard = StopOnPanic(&stop);
                while !stop.load(Ordering::Relaxed) {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = order.get(k) else { break };
                    // Each slot is taken by exactly one thread; the lock only proves it.
                    let mut item = slots[i].lock().unwrap_or_else(PoisonError::into_inner);
                    f(&mut item);
                }
            });
        }
    });
}

/// Sets the flag when dropped during a panic.
struct StopOnPanic<'a>(&'a AtomicBool);

impl Drop for StopOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// The start priority of a cell for [`for_each_by_priority`] (higher starts earlier): the
/// LSTM baseline first, every other cell in plan order (ties keep it).
///
/// At the thesis' sizes a paper seed takes days on two cores, so a run spans many sessions;
/// starting cells in plan order fills the report's tables in order (Table 6.1's models
/// first) instead of leaving every table half done. The LSTM (two 256-wide layers per node
/// over all 50 + ps frames) is the slowest training per epoch, so it starts at once rather
/// than fourth. Only the start order depends on it.
pub fn cost_rank(spec: &ModelSpec) -> u64 {
    u64::from(spec.kind == ModelKind::Lstm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;

    #[test]
    fn every_item_runs_once_whatever_the_worker_count() {
        for workers in [0, 1, 2, 3, 8] {
            let mut items: Vec<(u64, u32)> = (0..17).map(|i| ((i * 7 % 5) as u64, 0)).collect();
            let calls = AtomicU32::new(0);
            for_each_by_priority(
                &mut items,
                workers,
                |x| x.0,
                |x| {
                    x.1 += 1;
                    calls.fetch_add(1, Ordering::Relaxed);
                },
            );
            assert!(
                items.iter().all(|x| x.1 == 1),
                "{workers} workers: {items:?}"
            );
            assert_eq!(calls.load(Ordering::Relaxed), 17);
        }
    }

    #[test]
    fn one_worker_starts_by_decreasing_priority_ties_in_slice_order() {
        let mut items: Vec<(u64, usize)> = vec![(1, 0), (3, 1), (1, 2), (2, 3), (3, 4)];
        let seen = Mutex::new(Vec::new());
        for_each_by_priority(&mut items, 1, |x| x.0, |x| seen.lock().unwrap().push(x.1));
        assert_eq!(seen.into_inner().unwrap(), [1, 4, 3, 0, 2]);
    }

    #[test]
    fn two_workers_run_at_the_same_time() {
        // Each of the first two items waits until both have started: with one thread at a
        // time this would never finish, so the test would hang and time out, not pass.
        let started = AtomicU32::new(0);
        let mut items = [0u8; 2];
        for_each_by_priority(
            &mut items,
            2,
            |_| 0,
            |_| {
                started.fetch_add(1, Ordering::SeqCst);
                let t0 = std::time::Instant::now();
                while started.load(Ordering::SeqCst) < 2 {
                    assert!(
                        t0.elapsed() < std::time::Duration::from_secs(30),
                        "the second worker never started"
                    );
                    std::thread::yield_now();
                }
            },
        );
        assert_eq!(started.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn a_panic_stops_the_other_workers_taking_new_items() {
        // Item 0 panics at once; without the stop the other worker would run all 199 other
        // items (4 s); with it, only those it starts while the panic is being reported.
        let started = AtomicU32::new(0);
        let mut items: Vec<u32> = (0..200).collect();
        let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            for_each_by_priority(
                &mut items,
                2,
                |_| 0,
                |x| {
                    started.fetch_add(1, Ordering::SeqCst);
                    if *x == 0 {
                        panic!("item 0 fails");
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                },
            )
        }));
        assert!(res.is_err(), "the panic reaches the caller");
        assert!(started.load(Ordering::SeqCst) < 200, "{started:?}");
    }

    #[test]
    fn workers_take_the_request_or_the_cores_up_to_the_cap() {
        assert_eq!(workers(NonZeroUsize::new(3)), 3);
        assert_eq!(workers(NonZeroUsize::new(64)), 64);
        let cores = std::thread::available_parallelism().map_or(1, NonZeroUsize::get);
        // The memory cap is tested on fixed figures below (the machine's varies between reads).
        let w = workers(None);
        assert!((1..=cores.min(DEFAULT_MAX_WORKERS)).contains(&w), "{w}");
    }

    #[test]
    fn the_default_worker_count_fits_the_available_memory() {
        let gib = |g: u64| Some(g * 1024);
        let plan = |jobs: usize, cores, mem| plan_workers(NonZeroUsize::new(jobs), cores, mem);
        // Enough memory: one per core, up to the cap, no note.
        assert_eq!(
            plan(0, 2, gib(24)),
            WorkerPlan {
                count: 2,
                note: None
            }
        );
        assert_eq!(plan(0, 64, gib(512)).count, DEFAULT_MAX_WORKERS);
        assert_eq!(
            plan(0, 4, None),
            WorkerPlan {
                count: 4,
                note: None
            }
        );
        assert_eq!(plan(0, 0, None).count, 1);
        // a --jobs whose memory product overflows 64 bits (it wrapped to 2048 MiB)
        let note = plan(1 << 62, 2, gib(24)).note.unwrap_or_default();
        assert!(note.contains(&u64::MAX.to_string()), "{note}");
        // 5 GiB holds two paper cells of 2 GiB: two of the four cores, said so.
        let p = plan(0, 4, gib(5));
        assert_eq!(p.count, 2);
        assert!(
            p.note.as_deref().is_some_and(|n| n.contains("5120 MiB")),
            "{p:?}"
        );
        // Less than one cell's worth still runs one.
        assert_eq!(plan(0, 4, Some(512)).count, 1);
        // An explicit count is kept, with a note only if it may not fit.
        assert_eq!(
            plan(3, 2, gib(24)),
            WorkerPlan {
                count: 3,
                note: None
            }
        );
        let p = plan(4, 2, gib(6));
        assert_eq!(p.count, 4);
        assert!(
            p.note
                .as_deref()
                .is_some_and(|n| n.starts_with("--jobs 4: ")),
            "{p:?}"
        );
        assert_eq!(plan(4, 2, None).note, None);
    }

    #[test]
    fn the_lstm_starts_first_and_the_rest_keeps_plan_order() {
        let spec = |kind, ps| ModelSpec {
            kind,
            supervised: false,
            edge_types: 2,
            prediction_steps: ps,
            encoder_hidden: None,
            patience: None,
        };
        let mut cells = vec![
            spec(ModelKind::HoldLast, 0),
            spec(ModelKind::Linear, 10),
            spec(ModelKind::Lstm, 10),
            spec(ModelKind::NriRnn, 10),
            spec(ModelKind::NriRnn, 25),
        ];
        let seen = Mutex::new(Vec::new());
        for_each_by_priority(&mut cells, 1, cost_rank, |c| {
            seen.lock().unwrap().push((c.kind, c.prediction_steps))
        });
        assert_eq!(
            seen.into_inner().unwrap(),
            [
                (ModelKind::Lstm, 10),
                (ModelKind::HoldLast, 0),
                (ModelKind::Linear, 10),
                (ModelKind::NriRnn, 10),
                (ModelKind::NriRnn, 25),
            ]
        );
    }
}
