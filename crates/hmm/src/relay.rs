//! Parallel jobs whose progress reaches the calling thread only.
//!
//! [`run`] is how the engine runs a batch of restarts ([`crate::BaumWelch::fit_from_data`]),
//! and how a model built on the engine can run its own restarts the same way: the jobs run in
//! parallel on the current rayon pool, started in order, and every progress report they make
//! is relayed to the thread that called [`run`], which alone calls the observer (so a
//! callback that must run on the caller's thread, such as a terminal progress bar or a Python
//! function, can). A stop — the observer's answer, or a job's own signal through the shared
//! flag — ends the running jobs at their next report and keeps the ones not yet started from
//! starting.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, PoisonError, mpsc};
use std::time::Duration;

/// Runs `job(0)`, …, `job(n_jobs − 1)` in parallel on the current rayon pool, started in
/// order, and returns their results in order (`None` for a job that did not start because of
/// a stop).
///
/// Each job reports progress through the callback it is given, which answers `true` when
/// the job should stop. The reports reach `observer` on the calling thread, interleaved as the
/// jobs make them; once `observer` has answered `true` (or `stop` is set, e.g. by a job that
/// failed) nothing more reaches it, `stop` is set, every job's callback answers `true` and jobs
/// not yet started do not start.
///
/// A single job runs on the calling thread itself, which then calls `observer` directly.
/// Called from outside the pool (the usual case), a job waits for the observer's answer to
/// each report, so the job that reported a stop ends at once. Called from a worker of the pool
/// (which must also help run the jobs and so cannot wait for itself), reports are relayed
/// without waiting and a stop reaches the jobs a little later. Either way, results of jobs that
/// are not stopped do not depend on timing or on the number of threads as long as each job is
/// deterministic on its own.
pub fn run<P, R, O, J>(n_jobs: usize, stop: &AtomicBool, observer: &mut O, job: J) -> Vec<Option<R>>
where
    P: Clone + Send,
    R: Send,
    O: FnMut(&P) -> bool + ?Sized,
    J: Fn(usize, &mut dyn FnMut(&P) -> bool) -> R + Sync,
{
    if n_jobs == 1 {
        if stop.load(Ordering::Relaxed) {
            return vec![None];
        }
        let result = job(0, &mut |p: &P| {
            if stop.load(Ordering::Relaxed) {
                return true;
            }
            let answer = observer(p);
            if answer {
                stop.store(true, Ordering::Relaxed);
            }
            answer
        });
        return vec![Some(result)];
    }
    let results: Vec<Mutex<Option<R>>> = (0..n_jobs).map(|_| Mutex::new(None)).collect();
    let wait_for_answer = rayon::current_thread_index().is_none();
    type Message<P> = (P, Option<mpsc::Sender<bool>>);
    let (tx, rx) = mpsc::channel::<Message<P>>();
    let job = &job;
    rayon::in_place_scope_fifo(|scope| {
        // owned by this closure, so that an observer that panics drops the receiver (and the
        // answers the jobs wait for) before the scope waits for the jobs: they see a closed
        // channel, stop, and the panic goes on to the caller
        let rx = rx;
        for i in 0..n_jobs {
            let (tx, results) = (tx.clone(), &results);
            scope.spawn_fifo(move |_| {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                let result = job(i, &mut |p: &P| {
                    if stop.load(Ordering::Relaxed) {
                        return true;
                    }
                    if wait_for_answer {
                        let (answer, get) = mpsc::channel();
                        // a closed channel means the caller is gone: stop
                        tx.send((p.clone(), Some(answer))).is_err() || get.recv().unwrap_or(true)
                    } else {
                        tx.send((p.clone(), None)).is_err() || stop.load(Ordering::Relaxed)
                    }
                });
                *results[i].lock().unwrap_or_else(PoisonError::into_inner) = Some(result);
            });
        }
        drop(tx);
        // nothing reaches the observer after it asked to stop
        let mut deliver = |(p, answer): Message<P>| {
            if !stop.load(Ordering::Relaxed) && observer(&p) {
                stop.store(true, Ordering::Relaxed);
            }
            if let Some(a) = answer {
                // the job may have ended meanwhile; nothing to tell it then
                let _ = a.send(stop.load(Ordering::Relaxed));
            }
        };
        loop {
            match rx.try_recv() {
                Ok(m) => deliver(m),
                Err(mpsc::TryRecvError::Disconnected) => break,
                Err(mpsc::TryRecvError::Empty) => {
                    // a worker of the pool helps with the jobs; another thread waits
                    if !matches!(rayon::yield_now(), Some(rayon::Yield::Executed)) {
                        match rx.recv_timeout(Duration::from_millis(20)) {
                            Ok(m) => deliver(m),
                            Err(mpsc::RecvTimeoutError::Disconnected) => break,
                            Err(mpsc::RecvTimeoutError::Timeout) => {}
                        }
                    }
                }
            }
        }
    });
    results
        .into_iter()
        .map(|r| r.into_inner().unwrap_or_else(PoisonError::into_inner))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_order_and_reports_reach_the_caller() {
        let stop = AtomicBool::new(false);
        let caller = std::thread::current().id();
        let mut seen = Vec::new();
        let out = run(
            5,
            &stop,
            &mut |p: &(usize, usize)| {
                assert_eq!(std::thread::current().id(), caller);
                seen.push(*p);
                false
            },
            |i, report| {
                for k in 0..3 {
                    assert!(!report(&(i, k)));
                }
                i * 10
            },
        );
        assert_eq!(out, vec![Some(0), Some(10), Some(20), Some(30), Some(40)]);
        seen.sort_unstable();
        let all: Vec<_> = (0..5).flat_map(|i| (0..3).map(move |k| (i, k))).collect();
        assert_eq!(seen, all);
        assert!(!stop.load(Ordering::Relaxed));
    }

    #[test]
    fn a_stop_ends_the_reporting_job_and_nothing_reaches_the_observer_after_it() {
        let stop = AtomicBool::new(false);
        let mut calls = 0;
        let out = run(
            3,
            &stop,
            &mut |_: &usize| {
                calls += 1;
                true
            },
            |i, report| {
                let mut reports = 0;
                while reports < 100 {
                    reports += 1;
                    if report(&i) {
                        break;
                    }
                }
                reports
            },
        );
        assert_eq!(calls, 1);
        assert!(stop.load(Ordering::Relaxed));
        // every job that started stopped at its first report (the caller is outside the pool,
        // so each waits for the answer)
        for r in out.iter().flatten() {
            assert_eq!(*r, 1);
        }
        assert!(out.iter().any(Option::is_some));
    }

    #[test]
    fn a_single_job_runs_on_the_calling_thread_and_its_stop_is_kept() {
        let stop = AtomicBool::new(false);
        let caller = std::thread::current().id();
        let mut calls = 0;
        let out = run(
            1,
            &stop,
            &mut |k: &usize| {
                calls += 1;
                *k == 2
            },
            |_, report| {
                assert_eq!(std::thread::current().id(), caller);
                let mut k = 0;
                while !report(&k) {
                    k += 1;
                }
                // after the stop every report answers `true` without reaching the observer
                assert!(report(&(k + 1)));
                k
            },
        );
        assert_eq!(out, vec![Some(2)]);
        assert_eq!(calls, 3);
        assert!(stop.load(Ordering::Relaxed));
    }

    #[test]
    fn an_observer_that_panics_stops_the_jobs_and_the_panic_reaches_the_caller() {
        let stop = AtomicBool::new(false);
        let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run(
                3,
                &stop,
                &mut |_: &usize| -> bool { panic!("the observer fails") },
                |i, report| {
                    // every job reports until told to stop; a closed channel is a stop
                    let mut reports = 0;
                    while !report(&i) {
                        reports += 1;
                    }
                    reports
                },
            )
        }));
        assert!(out.is_err());
    }

    #[test]
    fn from_inside_a_one_thread_pool_the_caller_helps_and_every_report_arrives() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("a pool");
        let (out, seen) = pool.install(|| {
            let stop = AtomicBool::new(false);
            let mut seen = 0;
            let out = run(
                4,
                &stop,
                &mut |_: &usize| {
                    seen += 1;
                    false
                },
                |i, report| {
                    for _ in 0..2 {
                        report(&i);
                    }
                    i + 1
                },
            );
            (out, seen)
        });
        assert_eq!(out, vec![Some(1), Some(2), Some(3), Some(4)]);
        assert_eq!(seen, 8);
    }
}
