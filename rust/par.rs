//! A fork-safe rayon pool.
//!
//! rayon's global pool deadlocks in a process forked after the pool started
//! (the child inherits the pool's state but not its threads), and torch's
//! DataLoader forks its workers. So every parallel call goes through
//! [`install`], which uses a pool of this process's own.
//!
//! A fork copies memory but only the forking thread. A lock that another
//! thread held at that moment stays held in the child forever, so the child
//! must never wait on a lock that its parent may have held. The pools are
//! therefore kept in a [`Registry`] *per process id*: a child sees that the
//! registry it inherited belongs to another pid and makes its own (with a
//! fresh lock) without touching the inherited one, whose lock may be held by
//! a thread that does not exist in the child. The inherited registry and its
//! pools are leaked on purpose: dropping them would wait for threads that do
//! not exist there. The locks are only held for a lookup or an insert, never
//! while a pool is built or dropped.
#![allow(unsafe_code)] // one raw-pointer read of a leaked, never-freed registry

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::atomic::{AtomicPtr, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// The pools of one process, by the thread count they were built for.
struct Registry {
    pid: u32,
    pools: Mutex<Vec<(usize, Arc<ThreadPool>)>>,
}

/// The registry of the process that last made one: a pointer from
/// `Box::leak`, never freed.
static CURRENT: AtomicPtr<Registry> = AtomicPtr::new(std::ptr::null_mut());
static THREADS: AtomicUsize = AtomicUsize::new(0);

/// This process's registry, made (lock-free) on first use in each process.
fn registry() -> &'static Registry {
    let pid = std::process::id();
    loop {
        let p = CURRENT.load(Ordering::Acquire);
        // SAFETY: CURRENT is null or holds a pointer from `Box::leak` below,
        // which is never freed, so it is valid for 'static (and a forked child
        // has its own copy of that memory).
        if let Some(r) = unsafe { p.as_ref() }
            && r.pid == pid
        {
            return r;
        }
        let mine: &'static mut Registry = Box::leak(Box::new(Registry {
            pid,
            pools: Mutex::new(Vec::new()),
        }));
        let mine_ptr: *mut Registry = mine;
        if CURRENT
            .compare_exchange(p, mine_ptr, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
        {
            return mine;
        }
        // another thread of this process installed one first: use that (the
        // few bytes of ours stay leaked)
    }
}

fn lock(r: &Registry) -> MutexGuard<'_, Vec<(usize, Arc<ThreadPool>)>> {
    r.pools.lock().unwrap_or_else(|e| e.into_inner())
}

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
    let old: Vec<(usize, Arc<ThreadPool>)> = {
        let mut pools = lock(registry());
        let (keep, old) = std::mem::take(&mut *pools)
            .into_iter()
            .partition(|(k, _)| *k == want);
        *pools = keep;
        old
    };
    drop(old); // outside the lock: dropping a pool signals its threads
}

fn build(n: usize) -> Arc<ThreadPool> {
    ThreadPoolBuilder::new()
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
        })
}

fn pool() -> Arc<ThreadPool> {
    let n = num_threads();
    let reg = registry();
    if let Some((_, p)) = lock(reg).iter().find(|(k, _)| *k == n) {
        return p.clone();
    }
    // built outside the lock (it starts threads); a pool that another thread
    // built meanwhile wins, and ours is dropped
    let fresh = build(n);
    let mut pools = lock(reg);
    if let Some((_, p)) = pools.iter().find(|(k, _)| *k == n) {
        let p = p.clone();
        drop(pools);
        drop(fresh);
        return p;
    }
    pools.push((n, fresh.clone()));
    fresh
}

/// Run `f` inside this process's pool (rayon calls in `f` use it).
pub fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    // Even with one thread we install a pool: a bare par_iter would otherwise
    // start rayon's global (fork-unsafe) pool.
    pool().install(f)
}

/// Run `f` on a thread of this process's pool without waiting for it (rayon
/// calls in `f` use that pool). A panic in `f` aborts the process, as rayon
/// does for `spawn`: catch it inside `f`.
pub fn spawn(f: impl FnOnce() + Send + 'static) {
    pool().spawn(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pools_follow_the_thread_count() {
        let a = install(rayon::current_num_threads);
        set_num_threads(3);
        assert_eq!(install(rayon::current_num_threads), 3);
        assert_eq!(lock(registry()).len(), 1);
        set_num_threads(0);
        assert_eq!(install(rayon::current_num_threads), a);
        assert_eq!(registry().pid, std::process::id());
    }
}
