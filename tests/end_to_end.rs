//! End-to-end checks through the `flowhoi` facade: a physical sequence goes to disk and back,
//! through canonicalisation and normalisation, and the object features are reproducible.
#![allow(clippy::unwrap_used, missing_docs)]

use flowhoi::hoi_repr::bps::BpsBasis;
use flowhoi::hoi_repr::canonical::{TRANSITION_FRAME, canonicalize, uncanonicalize};
use flowhoi::hoi_repr::mesh::{ObjectMesh, unit_cube};
use flowhoi::hoi_repr::normalize::{Normalizer, ProjectionUse};
use flowhoi::hoi_repr::npy::{NpyArray, read_npz, write_npz};
use flowhoi::hoi_repr::object_pose::ObjectPose;
use flowhoi::hoi_repr::rotation::{rot6d_from_rotmat, rotmat_from_axis_angle};
use flowhoi::hoi_repr::{FrameLayout, Hand, HoiSequence};
use nalgebra::Vector3;

fn moving_sequence() -> HoiSequence {
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 120).unwrap();
    for t in 0..120 {
        let s = t as f32 / 119.0;
        let r = rotmat_from_axis_angle(&Vector3::new(0.1 * s, -0.4 * s, 1.2 * s));
        let pose = ObjectPose::from_column_rotation(&r, Vector3::new(0.1, 0.2 * s, 0.8 + 0.1 * s));
        let mut f = seq.frame_mut(t).unwrap();
        f.set_object_pose(&pose).unwrap();
        f.set_wrist_position(Hand::Left, Vector3::new(-0.2, 0.1 * s, 0.9));
        f.set_wrist_position(Hand::Right, Vector3::new(0.2, -0.1 * s, 0.9));
        f.set_orientation_6d(Hand::Right, &rot6d_from_rotmat(&r));
        f.set_pose_pca(Hand::Left, &[0.1 * s; 24]).unwrap();
    }
    seq
}

#[test]
fn sequence_survives_disk_canonicalisation_and_normalisation() {
    let seq = moving_sequence();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seq.npy");
    seq.write_npy(&path).unwrap();
    let read = HoiSequence::read_npy(&path, &FrameLayout::GRAB_117).unwrap();
    assert_eq!(read, seq);

    let c = canonicalize(&read, TRANSITION_FRAME).unwrap();
    assert_eq!(
        c.anchor,
        read.frame(TRANSITION_FRAME)
            .unwrap()
            .object_translation()
            .unwrap()
    );

    let norm = Normalizer::new(&[0.05; 117], &[0.3; 117], (1.0, 0.0)).unwrap();
    let z = norm
        .transform_sequence(&c.sequence, ProjectionUse::Default)
        .unwrap();
    let phys = norm
        .inverse_to_sequence(&z, &FrameLayout::GRAB_117, ProjectionUse::Default)
        .unwrap();
    let back = uncanonicalize(&phys, &c.anchor);
    for (a, b) in back.as_slice().iter().zip(seq.as_slice()) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn object_features_are_deterministic_and_stored_by_name() {
    let (v, f) = unit_cube();
    let mesh = ObjectMesh::new(v.iter().map(|p| p * 0.05).collect(), f).unwrap();
    let a = BpsBasis::flowhoi().encode_mesh(&mesh);
    let b = BpsBasis::flowhoi().encode_mesh(&mesh);
    assert_eq!(a, b);
    // Every basis point inside the 5 cm cube is at most 2.5 cm from a face.
    assert!(a.distances.iter().all(|&d| d <= 0.15));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bps.npz");
    let deltas = NpyArray::new(vec![1024, 3], a.deltas_flat()).unwrap();
    write_npz(&path, &[("cube", &deltas)]).unwrap();
    let back = read_npz::<f32>(&path).unwrap();
    assert_eq!(back, vec![("cube".to_string(), deltas)]);
}
