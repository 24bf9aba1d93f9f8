//! A tour of the FlowHOI frame representation on synthetic data: build a 200-frame two-hand
//! sequence around a cube, fill the per-joint signed distances, canonicalise at the transition
//! frame, normalise, encode the object with BPS and write numpy files.
//!
//! ```text
//! cargo run --release --example frame_tour -- [OUT_DIR]
//! ```
//!
//! Runs offline; asserts its own round trips.

use std::path::PathBuf;

use anyhow::{Context, ensure};
use flowhoi::hoi_repr::bps::BpsBasis;
use flowhoi::hoi_repr::canonical::{TRANSITION_FRAME, canonicalize, uncanonicalize};
use flowhoi::hoi_repr::mesh::{ObjectMesh, unit_cube};
use flowhoi::hoi_repr::normalize::{Normalizer, ProjectionUse};
use flowhoi::hoi_repr::npy::{NpyArray, write_npy};
use flowhoi::hoi_repr::object_pose::ObjectPose;
use flowhoi::hoi_repr::rotation::{rot6d_from_rotmat, rotmat_from_axis_angle};
use flowhoi::hoi_repr::sdf::{SignMode, joint_distances};
use flowhoi::hoi_repr::{FrameLayout, Hand, HoiSequence};
use nalgebra::{Point3, Vector3};

const FRAMES: usize = 200;
const CUBE_SIDE: f32 = 0.08;

fn main() -> anyhow::Result<()> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/frame_tour".into()),
    );
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;

    let (v, f) = unit_cube();
    let cube = ObjectMesh::new(v.iter().map(|p| p * CUBE_SIDE).collect(), f)?;
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, FRAMES)?;
    for t in 0..FRAMES {
        let s = t as f32 / (FRAMES - 1) as f32;
        // The object rests until the transition frame, then lifts and turns.
        let lift = (s - 0.25).max(0.0);
        let pose = ObjectPose::from_column_rotation(
            &rotmat_from_axis_angle(&Vector3::new(0.0, 0.0, 1.5 * lift)),
            Vector3::new(0.0, 0.0, 0.8 + 0.3 * lift),
        );
        let mut frame = seq.frame_mut(t)?;
        frame.set_object_pose(&pose)?;
        for (hand, side) in [(Hand::Left, -1.0f32), (Hand::Right, 1.0)] {
            // Each hand approaches from 40 cm to 6 cm of the cube centre and stays there.
            let reach = 0.06 + 0.34 * (1.0 - (s / 0.25).min(1.0));
            let wrist = pose.world_t_obj() + Vector3::new(side * reach, 0.0, 0.02);
            frame.set_wrist_position(hand, wrist);
            let orient = rotmat_from_axis_angle(&Vector3::new(0.0, side * 0.5, 0.0));
            frame.set_orientation_6d(hand, &rot6d_from_rotmat(&orient));
            // 21 stand-in joints on a line from the wrist toward the object.
            let joints: Vec<Point3<f32>> = (0..21)
                .map(|k| Point3::from(wrist - Vector3::x() * side * 0.002 * k as f32))
                .collect();
            let d = joint_distances(&cube, &pose, &joints, SignMode::Signed)?;
            frame.set_joint_distances(hand, &d)?;
        }
    }

    let canonical = canonicalize(&seq, TRANSITION_FRAME)?;
    let back = uncanonicalize(&canonical.sequence, &canonical.anchor);
    let err = back
        .as_slice()
        .iter()
        .zip(seq.as_slice())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    ensure!(err < 1e-6, "canonicalisation round trip is off by {err}");

    // Per-feature statistics of this one sequence stand in for a dataset's Mean/Std.
    let dim = seq.dim();
    let mean: Vec<f64> = (0..dim)
        .map(|j| {
            seq.iter_frames()
                .map(|f| f64::from(f.as_slice()[j]))
                .sum::<f64>()
                / FRAMES as f64
        })
        .collect();
    let std: Vec<f64> = (0..dim)
        .map(|j| {
            let var = seq
                .iter_frames()
                .map(|f| (f64::from(f.as_slice()[j]) - mean[j]).powi(2))
                .sum::<f64>();
            (var / FRAMES as f64).sqrt().max(1e-3)
        })
        .collect();
    let norm = Normalizer::new(&mean, &std, (1.0, 0.0))?;
    let z = norm.transform_sequence(&canonical.sequence, ProjectionUse::Default)?;
    let phys = norm.inverse_to_sequence(&z, &FrameLayout::GRAB_117, ProjectionUse::Default)?;
    let err = phys
        .as_slice()
        .iter()
        .zip(canonical.sequence.as_slice())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    ensure!(err < 1e-5, "normalisation round trip is off by {err}");

    let bps = BpsBasis::flowhoi().encode_mesh(&cube);
    seq.write_npy(out.join("sequence.npy"))?;
    canonical
        .sequence
        .write_npy(out.join("sequence_canonical.npy"))?;
    write_npy(
        out.join("normalised.npy"),
        &NpyArray::new(vec![FRAMES, dim], z)?,
    )?;
    write_npy(
        out.join("bps_deltas.npy"),
        &NpyArray::new(vec![1024, 3], bps.deltas_flat())?,
    )?;

    let t_g = seq.frame(TRANSITION_FRAME)?;
    println!(
        "{{\"frames\": {FRAMES}, \"dim\": {dim}, \"anchor\": [{:.3}, {:.3}, {:.3}], \
         \"right_tip_distance_at_t_g_m\": {:.4}, \"bps_mean_distance_m\": {:.4}, \"out\": \"{}\"}}",
        canonical.anchor.x,
        canonical.anchor.y,
        canonical.anchor.z,
        t_g.joint_distances(Hand::Right)[20],
        bps.distances.iter().sum::<f32>() / bps.distances.len() as f32,
        out.display()
    );
    Ok(())
}
