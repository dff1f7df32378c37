//! Threads left idle by the scheduler speed up the remaining cells' products. Its own test
//! binary: the products' parallelism is process-wide.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::num::NonZeroUsize;
use std::sync::Mutex;

use smg_autodiff::{Parallelism, parallelism};
use smg_experiments::schedule::for_each_by_priority;

#[test]
fn idle_workers_lend_threads_to_products_and_the_setting_is_restored() {
    // Two workers, a short and a long item: while the long one runs alone its products
    // get both threads; afterwards products are sequential again.
    let seen = Mutex::new(Vec::new());
    let mut items = [2u64, 1];
    for_each_by_priority(
        &mut items,
        2,
        |&x| x,
        |&mut x| {
            if x == 2 {
                // Wait until the short item is done and its worker has retired.
                let t0 = std::time::Instant::now();
                while parallelism() == Parallelism::Sequential {
                    assert!(t0.elapsed() < std::time::Duration::from_secs(30));
                    std::thread::yield_now();
                }
            }
            seen.lock().unwrap().push((x, parallelism()));
        },
    );
    let two = Parallelism::Rayon(NonZeroUsize::new(2).unwrap());
    assert_eq!(
        seen.into_inner().unwrap(),
        [(1, Parallelism::Sequential), (2, two)]
    );
    assert_eq!(parallelism(), Parallelism::Sequential);
    // One item on two workers: its products get both threads from the start.
    let mut one = [0u8];
    let got = Mutex::new(None);
    for_each_by_priority(
        &mut one,
        2,
        |_| 0,
        |_| *got.lock().unwrap() = Some(parallelism()),
    );
    assert_eq!(got.into_inner().unwrap(), Some(two));
    assert_eq!(parallelism(), Parallelism::Sequential);
}
