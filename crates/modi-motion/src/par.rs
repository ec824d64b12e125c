//! A minimal scoped-thread parallel map for batch work (decode, FK), without a thread-pool dependency.

/// `f(i, &mut items[i])` for every item on up to `available_parallelism()` threads; results in order.
pub(crate) fn par_for_each_mut<T: Send, R: Send>(items: &mut [T], f: impl Fn(usize, &mut T) -> R + Sync) -> Vec<R> {
    const MIN_PER_THREAD: usize = 16;
    let n = items.len();
    let threads = std::thread::available_parallelism().map(|p| p.get()).unwrap_or(1).min(n / MIN_PER_THREAD).max(1);
    if threads == 1 {
        return items.iter_mut().enumerate().map(|(i, x)| f(i, x)).collect();
    }
    let chunk = n.div_ceil(threads);
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks_mut(chunk)
            .enumerate()
            .map(|(k, part)| s.spawn(move || part.iter_mut().enumerate().map(|(i, x)| f(k * chunk + i, x)).collect::<Vec<R>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("worker thread panicked")).collect()
    })
}
