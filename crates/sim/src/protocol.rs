//! The evaluation protocol: trials per sequence, SR and HT, across sequences on all cores.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Serialize;

use crate::config::SimConfig;
use crate::error::Result;
use crate::sequence::SimSequence;
use crate::trial::{Scenario, TrialOutcome};

/// One sequence's trials.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceResult {
    /// The sequence.
    pub name: String,
    /// Every trial.
    pub trials: Vec<TrialOutcome>,
    /// Successful trials over trials.
    pub success_rate: f64,
    /// Mean holding time of the successful trials, s (none without a success).
    pub holding_time: Option<f64>,
}

impl SequenceResult {
    /// Summarises `trials`.
    pub fn new(name: String, trials: Vec<TrialOutcome>) -> Self {
        let n = trials.len().max(1) as f64;
        let ok: Vec<&TrialOutcome> = trials.iter().filter(|t| t.success).collect();
        let holding_time = (!ok.is_empty())
            .then(|| ok.iter().map(|t| t.holding_time).sum::<f64>() / ok.len() as f64);
        SequenceResult {
            name,
            success_rate: ok.len() as f64 / n,
            holding_time,
            trials,
        }
    }
}

/// SR and HT over many sequences (the paper's equations: SR over all trials, HT over the
/// successful ones).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Sequences simulated.
    pub sequences: usize,
    /// Trials run.
    pub trials: usize,
    /// SR in `[0, 1]`.
    pub success_rate: f64,
    /// HT, s (none without a success).
    pub holding_time: Option<f64>,
}

impl Summary {
    /// Pools the trials of `results`.
    pub fn of(results: &[SequenceResult]) -> Self {
        let trials: Vec<&TrialOutcome> = results.iter().flat_map(|r| &r.trials).collect();
        let ok: Vec<&&TrialOutcome> = trials.iter().filter(|t| t.success).collect();
        Summary {
            sequences: results.len(),
            trials: trials.len(),
            success_rate: ok.len() as f64 / trials.len().max(1) as f64,
            holding_time: (!ok.is_empty())
                .then(|| ok.iter().map(|t| t.holding_time).sum::<f64>() / ok.len() as f64),
        }
    }
}

/// Runs every trial of `seq`.
///
/// # Errors
/// The errors of [`Scenario::new`].
pub fn simulate(seq: &SimSequence, config: &SimConfig) -> Result<SequenceResult> {
    let scenario = Scenario::new(seq, config)?;
    let trials = (0..config.protocol.trials)
        .map(|k| scenario.run_trial(k))
        .collect();
    Ok(SequenceResult::new(seq.name.clone(), trials))
}

/// `f` over `items`, `threads` at a time (0: all cores), results in input order: each worker
/// takes the next item, so the result does not depend on the number of threads. A panic in
/// `f` is resumed on the caller's thread.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    }
    .clamp(1, items.len().max(1));
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(item) = items.get(i) else { break };
                        let r = f(item);
                        if let Ok(mut slot) = slots[i].lock() {
                            *slot = Some(r);
                        }
                    }
                })
            })
            .collect();
        for w in workers {
            if let Err(panic) = w.join() {
                std::panic::resume_unwind(panic);
            }
        }
    });
    // Every slot was filled: a worker that panicked was resumed above.
    slots
        .into_iter()
        .filter_map(|m| m.into_inner().ok().flatten())
        .collect()
}

/// [`simulate`] for each sequence, `threads` at a time (0: all cores), in input order. The
/// results do not depend on the number of threads.
pub fn simulate_all(
    sequences: &[SimSequence],
    config: &SimConfig,
    threads: usize,
) -> Vec<Result<SequenceResult>> {
    parallel_map(sequences, threads, |s| simulate(s, config))
}
