//! What `flowhoi sim` writes for one sequence: the trials as JSON, and the recorded trial as
//! an animated `.glb` (robot links and object, at the simulated scale) and a PNG contact
//! sheet whose bars say, per key frame, whether the object was held.
//!
//! Every file is written through a temporary file and a rename.

use std::io::Write;
use std::path::{Path, PathBuf};

use flowhoi_export::rigid::{RigidTrack, render_rigid_sheet, write_rigid_glb};
use flowhoi_export::sheet::write_png;
use flowhoi_hoi_repr::npy::atomic_write;

use crate::error::{Error, Result};
use crate::protocol::SequenceResult;
use crate::trial::{RecordedFrame, Scenario, TrialOutcome};

/// The files of [`write_outputs`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimOutputs {
    /// `<stem>_sim.json`: every trial.
    pub json: PathBuf,
    /// `<stem>_sim.glb`: the recorded trial.
    pub glb: PathBuf,
    /// `<stem>_sim_sheet.png`.
    pub png: PathBuf,
}

impl SimOutputs {
    /// The paths under `dir` for `stem`.
    pub fn paths(dir: &Path, stem: &str) -> Self {
        SimOutputs {
            json: dir.join(format!("{stem}_sim.json")),
            glb: dir.join(format!("{stem}_sim.glb")),
            png: dir.join(format!("{stem}_sim_sheet.png")),
        }
    }
}

const OBJECT: [f32; 3] = [0.25, 0.5, 0.85];
const ROBOT: [f32; 3] = [0.55, 0.55, 0.58];

/// The bodies of a recorded trial as rigid tracks: the object, then every robot body.
pub fn tracks(scenario: &Scenario, frames: &[RecordedFrame]) -> Vec<RigidTrack> {
    let (v, f) = scenario.object_mesh();
    let mut out = vec![RigidTrack {
        name: "object".into(),
        vertices: v.to_vec(),
        faces: f.to_vec(),
        colour: OBJECT,
        poses: frames.iter().map(|fr| fr.object.cast::<f32>()).collect(),
    }];
    for (k, (side, model)) in scenario.robots().enumerate() {
        let side = format!("{side:?}").to_lowercase();
        for (b, (verts, faces)) in model.body_meshes().into_iter().enumerate() {
            if verts.is_empty() {
                continue;
            }
            out.push(RigidTrack {
                name: format!("{side}_{}", model.body_name(b).unwrap_or("body")),
                vertices: verts,
                faces,
                colour: ROBOT,
                poses: frames
                    .iter()
                    .map(|fr| {
                        fr.robots
                            .get(k)
                            .and_then(|r| r.get(b))
                            .copied()
                            .unwrap_or_default()
                            .cast::<f32>()
                    })
                    .collect(),
            });
        }
    }
    out
}

/// Eight key frames: the start, the approach, the grasp frame and five through the
/// manipulation.
fn key_frames(frames: usize, grasp: usize) -> Vec<usize> {
    let last = frames.saturating_sub(1);
    let g = grasp.min(last);
    let mut k = vec![0, g / 2, g];
    for i in 1..=5 {
        k.push(g + (last - g) * i / 5);
    }
    k.dedup();
    k
}

/// The bar colour of frame `f`: red from the first failure on, green while the hand holds
/// the object off the support, orange while it touches it on the support, grey otherwise.
fn bar(frame: &RecordedFrame, f: usize, outcome: &TrialOutcome) -> [u8; 3] {
    match outcome.failure {
        Some(fail) if f >= fail.frame => [200, 50, 40],
        _ if frame.contact_bodies > 0 && !frame.support => [60, 170, 80],
        _ if frame.contact_bodies > 0 => [235, 150, 40],
        _ => [150, 150, 150],
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes the JSON of `result` and the `.glb` and sheet of the recorded trial (`outcome`,
/// `frames`) under `dir` (which must exist).
///
/// # Errors
/// [`Error::Io`] for a failed write; [`Error::Sequence`] when the recording cannot be
/// exported (a pose that is not finite: a blow-up; the JSON is still written first).
pub fn write_outputs(
    dir: &Path,
    stem: &str,
    scenario: &Scenario,
    result: &SequenceResult,
    outcome: &TrialOutcome,
    frames: &[RecordedFrame],
) -> Result<SimOutputs> {
    let paths = SimOutputs::paths(dir, stem);
    let text = serde_json::to_string_pretty(result).map_err(|e| Error::Sequence {
        sequence: scenario.name().into(),
        reason: format!("the results do not serialise: {e}"),
    })?;
    atomic_write(&paths.json, |f| f.write_all(text.as_bytes())).map_err(|e| Error::Io {
        path: paths.json.clone(),
        source: std::io::Error::other(e),
    })?;
    let export = |e: flowhoi_export::Error| Error::Sequence {
        sequence: scenario.name().into(),
        reason: format!("the recorded trial cannot be exported: {e}"),
    };
    let t = tracks(scenario, frames);
    write_rigid_glb(&paths.glb, &t, scenario.fps() as f32).map_err(export)?;
    let keys = key_frames(frames.len(), scenario.grasp_frame());
    let bars: Vec<[u8; 3]> = keys.iter().map(|&f| bar(&frames[f], f, outcome)).collect();
    let img = render_rigid_sheet(&t, &keys, &bars, 192, 4).map_err(export)?;
    write_png(&paths.png, &img).map_err(|e| io(&paths.png)(std::io::Error::other(e)))?;
    Ok(paths)
}
