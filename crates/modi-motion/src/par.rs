//! A minimal scoped-thread parallel map for batch work (decode, FK), without a thread-pool dependency.

/// `(0..n).map(f)` computed on up to `available_parallelism()` threads (in order); serial for small `n`.
pub(crate) fn par_map<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    const MIN_PER_THREAD: usize = 16;
    let threads = std::thread::available_parallelism().map(|p| p.get()).unwrap_or(1).min(n / MIN_PER_THREAD).max(1);
    if threads == 1 {
        return (0..n).map(f).collect();
    }
    let chunk = n.div_ceil(threads);
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|k| s.spawn(move || (k * chunk..((k + 1) * chunk).min(n)).map(f).collect::<Vec<T>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("worker thread panicked")).collect()
    })
}
