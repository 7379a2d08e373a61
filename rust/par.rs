//! A fork-safe rayon pool.
//!
//! rayon's global pool deadlocks in a process forked after the pool started
//! (the child inherits the pool's state but not its threads), and torch's
//! DataLoader forks its workers. So every parallel call goes through
//! [`install`], which uses a pool built lazily *per process id*: a forked child
//! sees a foreign pid and builds its own pool. The parent's pool object is
//! leaked in the child on purpose: dropping it would wait for threads that do
//! not exist there.

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// This process's pool (with the thread count it was built for).
type Pools = Vec<(usize, Arc<ThreadPool>)>;
static POOL: Mutex<Option<(u32, Pools)>> = Mutex::new(None);
static THREADS: AtomicUsize = AtomicUsize::new(0);

fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The number of threads the kernels use (`RAYON_NUM_THREADS`, else all cores,
/// unless [`set_num_threads`] was called).
pub fn num_threads() -> usize {
    match THREADS.load(Ordering::Relaxed) {
        0 => default_threads(),
        n => n,
    }
}

/// Use `n` threads from now on (0 = back to the default). The pool of the
/// old size is dropped (its threads exit once idle): two live pools would
/// compete for the cores, since rayon workers spin for a while after a job.
pub fn set_num_threads(n: usize) {
    THREADS.store(n, Ordering::Relaxed);
    let want = num_threads();
    let mut guard = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((owner, pools)) = guard.as_mut()
        && *owner == std::process::id()
    {
        pools.retain(|(k, _)| *k == want);
    }
}

fn pool() -> Arc<ThreadPool> {
    let pid = std::process::id();
    let n = num_threads();
    let mut guard = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if guard.as_ref().is_some_and(|(owner, _)| *owner != pid) {
        // inherited through fork: the pools' threads do not exist here
        std::mem::forget(guard.take());
    }
    let (_, pools) = guard.get_or_insert_with(|| (pid, Vec::new()));
    if let Some((_, p)) = pools.iter().find(|(k, _)| *k == n) {
        return p.clone();
    }
    let pool = ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("fnp-{i}"))
        .build()
        .map(Arc::new)
        .unwrap_or_else(|_| {
            Arc::new(
                ThreadPoolBuilder::new()
                    .num_threads(1)
                    .build()
                    .expect("a one-thread rayon pool cannot fail to build"),
            )
        });
    pools.push((n, pool.clone()));
    pool
}

/// Run `f` inside this process's pool (rayon calls in `f` use it).
pub fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    // Even with one thread we install a pool: a bare par_iter would otherwise
    // start rayon's global (fork-unsafe) pool.
    pool().install(f)
}
