//! Independent channels' estimates on every core.
//!
//! An analyst's record has several channels (four DOFs, eight quadrant segments), each estimated
//! on its own; SciPy and NumPy run them one after another on one core. Here each thread takes
//! the next channel until none is left, so the result of every channel is exactly what the
//! one-channel function gives (the same operations in the same order: bit for bit), whatever the
//! number of cores.

use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `f` of every item, on up to `std::thread::available_parallelism()` scoped threads (never more
/// threads than items), in the order of `items`. A panic in `f` is resumed in the caller.
pub(crate) fn each_on_every_core<T: Sync, R: Send>(
    items: &[T],
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let threads = std::thread::available_parallelism()
        .map_or(1, NonZeroUsize::get)
        .min(items.len());
    if threads <= 1 {
        return items.iter().map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let done: Vec<Vec<(usize, R)>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(item) = items.get(i) else {
                            return mine;
                        };
                        mine.push((i, f(item)));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let mut results: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    for (i, r) in done.into_iter().flatten() {
        results[i] = Some(r);
    }
    results
        .into_iter()
        .map(|r| r.expect("every item is taken by exactly one thread"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_once_in_order() {
        let items: Vec<u64> = (0..37).collect();
        let calls = AtomicUsize::new(0);
        let got = each_on_every_core(&items, |&x| {
            calls.fetch_add(1, Ordering::Relaxed);
            x * x + 1
        });
        assert_eq!(got, items.iter().map(|x| x * x + 1).collect::<Vec<_>>());
        assert_eq!(calls.load(Ordering::Relaxed), items.len());
        assert!(each_on_every_core(&[] as &[u8], |_| 0).is_empty());
    }

    #[test]
    #[should_panic(expected = "item 3")]
    fn a_panic_reaches_the_caller() {
        let items: Vec<u32> = (0..8).collect();
        each_on_every_core(&items, |&x| {
            assert!(x != 3, "item {x}");
            x
        });
    }
}
