//! Writing retargeting results: arrays to `.npz`, names and convergence to JSON.
//!
//! Both writers go through a temporary file in the destination folder and rename it into
//! place, so a failed write never leaves a half-written file.

use std::io::Write;
use std::path::Path;

use flowhoi_hoi_repr::npy::{NpyArray, write_npz};
use nalgebra::Isometry3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::hand::{Retargeted, SolveReport};

fn matrices(poses: &[Isometry3<f64>]) -> Vec<f64> {
    let mut out = Vec::with_capacity(poses.len() * 16);
    for p in poses {
        let m = p.to_homogeneous();
        for r in 0..4 {
            for c in 0..4 {
                out.push(m[(r, c)]);
            }
        }
    }
    out
}

fn array(shape: Vec<usize>, data: Vec<f64>, path: &Path) -> Result<NpyArray<f64>> {
    NpyArray::new(shape, data).map_err(|source| Error::Npy {
        path: path.to_path_buf(),
        source,
    })
}

#[derive(Serialize)]
struct Summary<'a> {
    frames: usize,
    joint_names: &'a [String],
    mapped_keypoints: &'a [usize],
    mapped_links: &'a [String],
    mean_keypoint_error_m: f64,
    mean_error_per_keypoint_m: Vec<f64>,
    max_wrist_rotation_error_rad: f64,
    reports: &'a [SolveReport],
}

impl Retargeted {
    /// Writes `joints` (`T × dofs`), `base_pose` and `wrist_pose` (`T × 4 × 4`),
    /// `keypoint_error` (`T × mapped`) and `wrist_rotation_error` (`T`), all float64.
    pub fn write_npz(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let t = self.joints.len();
        let dofs = self.joint_names.len();
        let m = self.mapped_keypoints.len();
        let joints = array(vec![t, dofs], self.joints.concat(), path)?;
        let base = array(vec![t, 4, 4], matrices(&self.base), path)?;
        let wrist = array(vec![t, 4, 4], matrices(&self.wrist), path)?;
        let err = array(vec![t, m], self.keypoint_errors.concat(), path)?;
        let rot = array(vec![t], self.wrist_rotation_errors.clone(), path)?;
        write_npz(
            path,
            &[
                ("joints", &joints),
                ("base_pose", &base),
                ("wrist_pose", &wrist),
                ("keypoint_error", &err),
                ("wrist_rotation_error", &rot),
            ],
        )
        .map_err(|source| Error::Npy {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The JSON summary: joint and link names, error statistics and convergence reports.
    pub fn summary_json(&self) -> Result<String> {
        let summary = Summary {
            frames: self.joints.len(),
            joint_names: &self.joint_names,
            mapped_keypoints: &self.mapped_keypoints,
            mapped_links: &self.mapped_links,
            mean_keypoint_error_m: self.mean_keypoint_error(),
            mean_error_per_keypoint_m: self.mean_error_per_keypoint(),
            max_wrist_rotation_error_rad: self
                .wrist_rotation_errors
                .iter()
                .fold(0.0f64, |a, &b| a.max(b)),
            reports: &self.reports,
        };
        serde_json::to_string_pretty(&summary).map_err(|e| Error::Json {
            path: "<memory>".into(),
            message: e.to_string(),
        })
    }

    /// Writes [`Self::summary_json`] to `path`.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let text = self.summary_json().map_err(|e| match e {
            Error::Json { message, .. } => Error::Json {
                path: path.to_path_buf(),
                message,
            },
            other => other,
        })?;
        atomic_write_text(path, &text)
    }
}

/// Writes `text` to `path` via a temporary file and a rename.
pub(crate) fn atomic_write_text(path: &Path, text: &str) -> Result<()> {
    flowhoi_hoi_repr::npy::atomic_write(path, |f| f.write_all(text.as_bytes())).map_err(|e| {
        Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e),
        }
    })?;
    Ok(())
}
