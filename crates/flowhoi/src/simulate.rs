//! Physics simulation (`flowhoi-sim`) of a dataset split or of generated sequences: SR and HT
//! per sequence, to attach to an [`EvalReport`](flowhoi_metrics::report::EvalReport).
//!
//! Each sequence is uncanonicalised (or read from the generated directory, as
//! [`crate::eval`] reads it), retargeted to the Allegro hand at the robot's scale
//! ([`flowhoi_sim::prepare`]) and simulated [`SimConfig::protocol`]`.trials` times, across
//! sequences on all cores; the result does not depend on the number of threads.

use std::path::Path;

use flowhoi_data::dataset::{Sample, Selection};
use flowhoi_hoi_repr::progress::{Progress, Ticker};
use flowhoi_mano::HandModels;
use flowhoi_metrics::report::SimRow;
use flowhoi_sim::prepare::{PrepareOptions, allegro_retargeters, from_hoi, sim_retarget_config};
use flowhoi_sim::protocol::parallel_map;
use flowhoi_sim::{SequenceResult, SimConfig, simulate};

use crate::eval::{EvalError, open_checked, read_generated};
use crate::mesh::load_object_mesh;

/// The report row of a sequence's trials.
pub fn sim_row(r: &SequenceResult) -> SimRow {
    SimRow {
        trials: r.trials.len(),
        successes: r.trials.iter().filter(|t| t.success).count(),
        holding_time_s: r.holding_time,
    }
}

/// Simulates the sequences `selection` names (a split's part or all, at most a limit, a
/// shard), or the generated sequences in `generated` for them, each named by its dataset id (the name of its report row).
///
/// # Errors
/// [`EvalError`] naming the dataset, file or sequence for an unreadable dataset, a hand-model
/// mismatch (unless `allow_hand_mismatch`), a bad mesh, a sequence that cannot be simulated
/// (no hand near the object, NaN) or a bad config.
#[allow(clippy::too_many_arguments)]
pub fn simulate_dataset(
    dataset: &Path,
    selection: &Selection,
    generated: Option<&Path>,
    hands: &HandModels,
    allow_hand_mismatch: bool,
    config: &SimConfig,
    options: &PrepareOptions,
    progress: &dyn Progress,
) -> Result<Vec<(String, SequenceResult)>, EvalError> {
    let at = |path: &Path| {
        let path = path.to_path_buf();
        move |e: &dyn std::fmt::Display| EvalError {
            path: path.clone(),
            reason: e.to_string(),
        }
    };
    config.validate().map_err(|e| at(dataset)(&e))?;
    let (ds, samples) = open_checked(dataset, selection, hands, allow_hand_mismatch)?;
    let retargeters = allegro_retargeters(&sim_retarget_config()).map_err(|e| at(dataset)(&e))?;
    let tg = ds.manifest.grasp_frames.saturating_sub(1);
    let ticker = Ticker::new(progress, "simulated", samples.len());
    let one = |s: &Sample| -> Result<(String, SequenceResult), EvalError> {
        let mesh_path = ds
            .object_mesh_path(&s.meta.object)
            .map_err(|e| at(dataset)(&e))?;
        let mesh = load_object_mesh(&mesh_path).map_err(|e| at(&mesh_path)(&e))?;
        let seq = match generated {
            None => s
                .world_sequence()
                .map_err(|e| at(Path::new(&s.meta.id))(&e))?,
            Some(dir) => read_generated(dir, s, ds.manifest.frames)?,
        };
        let id = Path::new(&s.meta.id);
        let sim = from_hoi(
            &s.meta.id,
            &seq,
            hands.pair(),
            &mesh,
            tg,
            options,
            &retargeters,
        )
        .map_err(|e| at(id)(&e))?;
        let r = simulate(&sim, config).map_err(|e| at(id)(&e))?;
        ticker.tick();
        Ok((s.meta.id.clone(), r))
    };
    let results = parallel_map(&samples, 0, one);
    if results.len() != samples.len() {
        return Err(EvalError {
            path: dataset.into(),
            reason: "a simulation worker stopped before finishing".into(),
        });
    }
    results.into_iter().collect()
}
