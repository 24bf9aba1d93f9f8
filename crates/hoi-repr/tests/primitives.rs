//! Rotations, post-processing and normalisation against the released code's outputs.

use flowhoi_hoi_repr::normalize::{Normalizer, Projection, ProjectionUse};
use flowhoi_hoi_repr::rotation::{Rot6d, rot6d_from_rotmat_slice, rotmat_from_rot6d_slice};
use flowhoi_hoi_repr::{FrameLayout, HoiSequence};

use crate::common::{Fixture, assert_close};

#[test]
fn rot6d_to_matrix_matches_reference() {
    let fx = Fixture::primitives();
    let d6 = fx.f32("rot6d_to_matrix/in/d6");
    let want = fx.f32("rot6d_to_matrix/out/matrix");
    let mut got = vec![0.0; want.len()];
    rotmat_from_rot6d_slice(&d6, &mut got).unwrap();
    // Rows 8 and 9 (a2 nearly / exactly parallel to a1) are ill-conditioned: atol 1e-2.
    for row in 0..15 {
        let atol = if row == 8 || row == 9 { 1e-2 } else { 1e-6 };
        let r = row * 9..(row + 1) * 9;
        assert_close(
            &format!("rot6d row {row}"),
            &got[r.clone()],
            &want[r],
            atol,
            0.0,
        );
    }
}

#[test]
fn matrix_to_rot6d_matches_reference() {
    let fx = Fixture::primitives();
    let m = fx.f32("matrix_to_rot6d/in/matrix");
    let want = fx.f32("matrix_to_rot6d/out/d6");
    let mut got = vec![0.0; want.len()];
    rot6d_from_rotmat_slice(&m, &mut got).unwrap();
    assert_close("matrix_to_rot6d", &got, &want, 0.0, 0.0);
}

#[test]
fn released_post_processing_reorthonormalises_hand_orientations_only() {
    // recover_from_ric(..., object_rot_relative=False, add_obj_pos=False), the released call:
    // positions pass through, hand orientations go through 6D → matrix → 6D.
    let fx = Fixture::primitives();
    let data = fx.f32("recover_from_ric/in/data"); // [2, 1, 5, 117]
    let mut seq = HoiSequence::new(&FrameLayout::GRAB_117, data.clone()).unwrap();
    seq.reorthonormalize_hand_orientations();
    let pick = |s: &HoiSequence, range: std::ops::Range<usize>| -> Vec<f32> {
        s.iter_frames()
            .flat_map(|f| f.as_slice()[range.clone()].to_vec())
            .collect()
    };
    let out = "recover_from_ric/rel0_addpos0/out";
    assert_close(
        "pos left",
        &pick(&seq, 0..3),
        &fx.f32(&format!("{out}/positions_left")),
        0.0,
        0.0,
    );
    assert_close(
        "pos right",
        &pick(&seq, 3..6),
        &fx.f32(&format!("{out}/positions_right")),
        0.0,
        0.0,
    );
    assert_close(
        "orient l",
        &pick(&seq, 30..36),
        &fx.f32(&format!("{out}/global_orient_l")),
        1e-6,
        0.0,
    );
    assert_close(
        "orient r",
        &pick(&seq, 60..66),
        &fx.f32(&format!("{out}/global_orient_r")),
        1e-6,
        0.0,
    );
    // Everything else, the object 6D included, is untouched.
    let orig = HoiSequence::new(&FrameLayout::GRAB_117, data).unwrap();
    assert_eq!(pick(&seq, 108..117), pick(&orig, 108..117));
    let one = Rot6d::from_slice(&pick(&seq, 30..36)[..6]).unwrap();
    let twice = one.reorthonormalized();
    assert_close("idempotent", &twice.0, &one.0, 1e-6, 0.0);
}

fn fixture_normalizer(fx: &Fixture, scale_shift: (f64, f64)) -> Normalizer {
    let mean = fx.get("transform/in/mean").1;
    let std = fx.get("transform/in/std").1;
    let p = fx.f32("transform/in/P");
    let p_inv = fx.f32("transform/in/invP_stored");
    Normalizer::new(&mean, &std, scale_shift)
        .unwrap()
        .with_projection(Projection::new(117, p, p_inv).unwrap())
        .unwrap()
}

/// Bit-exact: the normaliser reproduces torch's f32 arithmetic, including its matmul order.
#[test]
fn transforms_match_reference() {
    let fx = Fixture::primitives();
    let n = fixture_normalizer(&fx, (1.0, 0.0));
    let pose = fx.f32("transform/in/pose"); // [2, 1, 5, 117]
    let z = fx.f32("transform/in/z");
    let tf = |mode| n.transform(&pose, mode).unwrap();
    let inv = |mode| n.inverse(&z, mode).unwrap();
    assert_close(
        "Tf_proj",
        &tf(ProjectionUse::Default),
        &fx.f32("transform/out/Tf_proj"),
        0.0,
        0.0,
    );
    assert_close(
        "Tf_noproj",
        &tf(ProjectionUse::Off),
        &fx.f32("transform/out/Tf_noproj"),
        0.0,
        0.0,
    );
    assert_close(
        "Inv_proj",
        &inv(ProjectionUse::Default),
        &fx.f32("transform/out/Inv_proj"),
        0.0,
        0.0,
    );
    assert_close(
        "Inv_noproj",
        &inv(ProjectionUse::Off),
        &fx.f32("transform/out/Inv_noproj"),
        0.0,
        0.0,
    );
    // The stored inverse is perturbed on purpose: the round trip is off by up to ~1e-3, and
    // must equal the reference's equally-off round trip.
    let rt = n
        .inverse(&tf(ProjectionUse::Default), ProjectionUse::Default)
        .unwrap();
    assert_close(
        "roundtrip",
        &rt,
        &fx.f32("transform/out/roundtrip_Inv_Tf_proj"),
        0.0,
        0.0,
    );
    let off = rt
        .iter()
        .zip(&pose)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(
        off > 1e-4,
        "a self-computed inverse would hide the stored one ({off})"
    );
}

#[test]
fn scale_shift_and_grasp_subset_match_reference() {
    let fx = Fixture::primitives();
    let pose = fx.f32("transform/in/pose");
    let z = fx.f32("transform/in/z");
    let ss = fixture_normalizer(&fx, (1.2, 0.05));
    let got = ss.transform(&pose, ProjectionUse::Default).unwrap();
    assert_close(
        "scaleshift Tf",
        &got,
        &fx.f32("transform/out/scaleshift_Tf_proj"),
        0.0,
        0.0,
    );
    let got = ss.inverse(&z, ProjectionUse::Default).unwrap();
    assert_close(
        "scaleshift Inv",
        &got,
        &fx.f32("transform/out/scaleshift_Inv_proj"),
        0.0,
        0.0,
    );

    let grasp = fixture_normalizer(&fx, (1.0, 0.0)).subset(0..108).unwrap();
    let pose108: Vec<f32> = pose
        .chunks_exact(117)
        .flat_map(|r| r[..108].to_vec())
        .collect();
    let z108: Vec<f32> = z
        .chunks_exact(117)
        .flat_map(|r| r[..108].to_vec())
        .collect();
    let got = grasp.transform(&pose108, ProjectionUse::Off).unwrap();
    assert_close(
        "grasp Tf",
        &got,
        &fx.f32("transform/out/grasp_Tf_noproj"),
        0.0,
        0.0,
    );
    let got = grasp.transform(&pose108, ProjectionUse::Default).unwrap();
    assert_close(
        "grasp Tf subP",
        &got,
        &fx.f32("transform/out/grasp_Tf_proj_subP"),
        0.0,
        0.0,
    );
    let got = grasp.inverse(&z108, ProjectionUse::Off).unwrap();
    assert_close(
        "grasp Inv",
        &got,
        &fx.f32("transform/out/grasp_Inv_noproj"),
        0.0,
        0.0,
    );
}
