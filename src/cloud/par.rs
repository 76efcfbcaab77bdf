//! Work split over the machine's cores: the planner's loops are a few milliseconds
//! long, so the helpers are rayon's pool, started once when the process starts
//! ([`start_helpers`]) and warm by the first loop. A thread spawned per loop cost
//! 0.5 ms a plan: its start, and the first touch of its fresh heap pages.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Starts the helper threads now (one per core beyond the caller's), so that their
/// start and their first heap pages are paid while the caller reads its inputs, not in
/// the first parallel loop.
pub fn start_helpers() {
    // `build_global` waits until its threads run (0.3 ms here): a short-lived thread
    // waits instead of the caller, who pays only the spawn (0.1 ms).
    let _ = std::thread::Builder::new()
        .name("start-helpers".into())
        .spawn(|| {
            let n = threads();
            if n > 1 {
                // An error only means that a pool is running already.
                let _ = rayon::ThreadPoolBuilder::new()
                    .num_threads(n - 1)
                    .build_global();
            }
        });
}

/// The cores this process may use (read once: the query reads cgroup files).
pub fn threads() -> usize {
    static THREADS: OnceLock<usize> = OnceLock::new();
    *THREADS.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// `(a(), b())`: `b` on a helper thread while the caller runs `a`, or one after the
/// other on a single core. Unlike `rayon::join` called from outside the pool, the
/// caller does its share instead of handing both to the pool and waiting.
pub fn both<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA,
    B: FnOnce() -> RB + Send,
    RB: Send,
{
    if threads() <= 1 {
        return (a(), b());
    }
    let mut rb = None;
    let ra = rayon::in_place_scope(|s| {
        s.spawn(|_| rb = Some(b()));
        a()
    });
    match rb {
        Some(rb) => (ra, rb),
        None => unreachable!("the scope ends after its spawned job"),
    }
}

/// `f(i)` for every `i` in `0..n`, in index order, computed on up to [`threads`]
/// threads (the caller's among them) in chunks of `chunk` indices handed out in turn.
/// Below two chunks it runs on the caller's thread alone.
pub fn map_indexed<T, F>(n: usize, chunk: usize, f: F) -> Vec<T>
where
    T: Send,
    F: Fn(usize) -> T + Sync,
{
    let chunk = chunk.max(1);
    let workers = threads().min(n.div_ceil(chunk));
    if workers <= 1 {
        return (0..n).map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let work = || {
        let mut done: Vec<(usize, Vec<T>)> = Vec::new();
        loop {
            let start = next.fetch_add(chunk, Ordering::Relaxed);
            if start >= n {
                return done;
            }
            let end = (start + chunk).min(n);
            done.push((start, (start..end).map(&f).collect()));
        }
    };
    // The caller works too (`in_place_scope`), the helpers take the spawned shares.
    let others = std::sync::Mutex::new(Vec::new());
    let mut parts: Vec<(usize, Vec<T>)> = rayon::in_place_scope(|s| {
        for _ in 1..workers {
            s.spawn(|_| {
                let p = work();
                others.lock().unwrap_or_else(|e| e.into_inner()).extend(p);
            });
        }
        work()
    });
    parts.extend(others.into_inner().unwrap_or_else(|e| e.into_inner()));
    parts.sort_unstable_by_key(|(start, _)| *start);
    parts.into_iter().flat_map(|(_, v)| v).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_returns_each_closure_its_own_result() {
        let data: Vec<u64> = (0..10_000).collect();
        let (a, b) = both(
            || data.iter().sum::<u64>(),
            || data.iter().map(|x| x * 2).max(),
        );
        assert_eq!((a, b), (49_995_000, Some(19_998)));
    }

    #[test]
    fn results_come_back_in_index_order() {
        for n in [0, 1, 5, 64, 1000] {
            let out = map_indexed(n, 7, |i| i * i);
            assert_eq!(out, (0..n).map(|i| i * i).collect::<Vec<_>>());
        }
    }
}
