//! Hand–object alignment (supplementary Sec. C, step 3) on the embedded hand.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use flowhoi_data::align::{AlignConfig, align_grasp, contact_report};
use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_mano::embedded::embedded_hand;
use flowhoi_mano::{HandParams, HandPose};
use nalgebra::{Matrix3, Point3, Vector3};

pub fn sphere(r: f32, n: usize) -> ObjectMesh {
    let mut v = vec![Point3::new(0.0, 0.0, r)];
    for i in 1..n {
        let th = std::f32::consts::PI * i as f32 / n as f32;
        for j in 0..2 * n {
            let ph = std::f32::consts::PI * j as f32 / n as f32;
            v.push(Point3::new(
                r * th.sin() * ph.cos(),
                r * th.sin() * ph.sin(),
                r * th.cos(),
            ));
        }
    }
    v.push(Point3::new(0.0, 0.0, -r));
    let m = 2 * n as u32;
    let ring = |i: u32, j: u32| 1 + (i - 1) * m + (j % m);
    let mut f = Vec::new();
    for j in 0..m {
        f.push([0, ring(1, j), ring(1, j + 1)]);
    }
    for i in 1..n as u32 - 1 {
        for j in 0..m {
            f.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            f.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    let last = v.len() as u32 - 1;
    for j in 0..m {
        f.push([ring(n as u32 - 1, j), last, ring(n as u32 - 1, j + 1)]);
    }
    ObjectMesh::new(v, f).unwrap()
}

fn closure_pca(model: &flowhoi_mano::HandModel, alpha: f32) -> Vec<f32> {
    let c = model.hands_components();
    let mean = model.hands_mean();
    (0..24)
        .map(|k| (0..45).map(|i| c[k * 45 + i] * mean[i] * alpha).sum())
        .collect()
}

fn setup(c: Vector3<f32>, alpha: f32) -> (HandParams, ObjectPose) {
    let hand = embedded_hand(Hand::Right);
    (
        HandParams::new(HandPose::Pca(closure_pca(hand, alpha))).flat_hand_mean(true),
        ObjectPose::from_column_rotation(&Matrix3::identity(), c),
    )
}

#[test]
fn alignment_turns_a_failing_grasp_into_one_that_meets_the_hypotheses() {
    let hand = embedded_hand(Hand::Right);
    let mesh = sphere(0.035, 16);
    let cfg = AlignConfig::default();
    // A closed hand around a sphere that sits too deep in the palm: the thumb misses and the
    // fingers penetrate.
    let (params, pose) = setup(Vector3::new(0.10, -0.06, -0.01), 1.5);
    let before = contact_report(hand, &params, &mesh, &pose, &cfg).unwrap();
    assert!(
        !before.ok && !before.thumb_in_contact && before.max_penetration > 0.02,
        "{before:?}"
    );
    let a = align_grasp(hand, &params, &mesh, &pose, &cfg).unwrap();
    assert_eq!(a.before, before);
    assert!(a.after.ok, "{:?}", a.after);
    assert!(a.after.thumb_in_contact && a.after.fingers_in_contact >= 3);
    assert!(a.after.max_penetration <= cfg.max_penetration);
    // The report of the aligned pose, recomputed from scratch, agrees.
    let mut pca = closure_pca(hand, 1.5);
    for (p, d) in pca.iter_mut().zip(&a.pca_delta) {
        *p += d;
    }
    let moved =
        ObjectPose::from_column_rotation(&Matrix3::identity(), pose.world_t_obj() + a.offset);
    let p2 = HandParams::new(HandPose::Pca(pca)).flat_hand_mean(true);
    let again = contact_report(hand, &p2, &mesh, &moved, &cfg).unwrap();
    assert_eq!(
        (again.ok, again.fingers_in_contact),
        (a.after.ok, a.after.fingers_in_contact)
    );
    for (x, y) in again.finger_distance.iter().zip(&a.after.finger_distance) {
        assert!((x - y).abs() < 1e-6, "{again:?} vs {:?}", a.after);
    }
}

#[test]
fn an_offset_alone_suffices_when_the_pose_already_fits_and_the_pose_is_left_alone() {
    let hand = embedded_hand(Hand::Right);
    let mesh = sphere(0.035, 16);
    let cfg = AlignConfig::default();
    // First find a pose that fits, then displace the object: stage 1 must undo the shift.
    let (params, pose) = setup(Vector3::new(0.10, -0.06, -0.01), 1.5);
    let a = align_grasp(hand, &params, &mesh, &pose, &cfg).unwrap();
    let mut pca = closure_pca(hand, 1.5);
    for (p, d) in pca.iter_mut().zip(&a.pca_delta) {
        *p += d;
    }
    let fitted = HandParams::new(HandPose::Pca(pca)).flat_hand_mean(true);
    let shift = Vector3::new(0.004, -0.006, 0.003);
    let displaced = ObjectPose::from_column_rotation(
        &Matrix3::identity(),
        pose.world_t_obj() + a.offset + shift,
    );
    let b = align_grasp(hand, &fitted, &mesh, &displaced, &cfg).unwrap();
    assert!(b.after.ok, "{:?}", b.after);
    assert!(b.pca_delta.is_empty(), "the pose stage ran");
    assert!(
        (b.offset + shift).norm() < 0.004,
        "offset {:?} vs shift {shift:?}",
        b.offset
    );
}

#[test]
fn a_pose_given_as_axis_angle_is_a_typed_error() {
    let hand = embedded_hand(Hand::Right);
    let p = HandParams::new(HandPose::AxisAngle([0.0; 45]));
    let e = align_grasp(
        hand,
        &p,
        &sphere(0.03, 8),
        &ObjectPose::identity(),
        &AlignConfig::default(),
    );
    assert!(e.unwrap_err().to_string().contains("PCA"));
}

#[test]
fn fingerpads_are_distal_vertices_of_every_finger() {
    let pads = flowhoi_data::align::fingerpad_vertices(embedded_hand(Hand::Left));
    assert!(
        pads.iter().all(|p| p.len() >= 8),
        "{:?}",
        pads.iter().map(Vec::len).collect::<Vec<_>>()
    );
    let _ = Point3::<f32>::origin();
}

#[test]
fn propagation_moves_the_object_and_pose_up_to_the_transition_and_recomputes_distances() {
    use flowhoi_data::align::{Alignment, ContactReport, propagate};
    use flowhoi_hoi_repr::object_pose::ObjectPose;
    use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};
    use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let mesh = sphere(0.035, 12);
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 4).unwrap();
    for t in 0..4 {
        let mut f = seq.frame_mut(t).unwrap();
        f.set_orientation_6d(Hand::Left, &flowhoi_hoi_repr::rotation::Rot6d::IDENTITY);
        f.set_orientation_6d(Hand::Right, &flowhoi_hoi_repr::rotation::Rot6d::IDENTITY);
        f.set_wrist_position(Hand::Right, Vector3::new(0.0, 0.0, 0.01 * t as f32));
        f.set_object_pose(&ObjectPose::from_column_rotation(
            &Matrix3::identity(),
            Vector3::new(0.1, -0.05, 0.0),
        ))
        .unwrap();
    }
    let report = ContactReport {
        finger_distance: [0.0; 5],
        max_penetration: 0.0,
        fingers_in_contact: 5,
        thumb_in_contact: true,
        ok: true,
    };
    let a = Alignment {
        offset: Vector3::new(0.01, 0.0, -0.02),
        pca_delta: vec![0.1; 24],
        before: report.clone(),
        after: report,
        loss: 0.0,
    };
    let before = seq.clone();
    propagate(&mut seq, Hand::Right, &a, 2, l, r, &mesh).unwrap();
    for t in 0..4 {
        let (f, g) = (before.frame(t).unwrap(), seq.frame(t).unwrap());
        let moved = t <= 2;
        let dt = g.object_translation().unwrap() - f.object_translation().unwrap();
        assert!(
            (dt - if moved { a.offset } else { Vector3::zeros() }).norm() < 1e-7,
            "frame {t}"
        );
        assert_eq!(g.pose_pca(Hand::Right)[3], if moved { 0.1 } else { 0.0 });
        assert_eq!(g.pose_pca(Hand::Left), f.pose_pca(Hand::Left));
        if moved {
            let out = r.forward(&r.params_from_frame(&g, Hand::Right)).unwrap();
            let d = joint_distances(
                &mesh,
                &g.object_pose().unwrap(),
                &out.joints21,
                SignMode::Signed,
            )
            .unwrap();
            assert_eq!(g.joint_distances(Hand::Right), &d[..]);
        } else {
            assert_eq!(
                g.joint_distances(Hand::Right),
                f.joint_distances(Hand::Right)
            );
        }
    }
    assert!(propagate(&mut seq, Hand::Right, &a, 4, l, r, &mesh).is_err());
}
