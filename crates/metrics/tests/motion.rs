//! Motion, feasibility and ablation metrics against numpy/scipy/trimesh
//! (`scripts/make_motion_fixtures.py`).
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::PathBuf;

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{NpyArray, NpyElement, read_npz_array};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};
use flowhoi_metrics::diversity::{pairwise_diversity, sample_diversity};
use flowhoi_metrics::feasibility::{FeasibilityFrame, feasibility};
use flowhoi_metrics::grasp::{HandAtTransition, grasp_error};
use flowhoi_metrics::kinematics::{
    angular_acceleration_and_jerk, final_displacement_error, mean_acceleration, mean_jerk,
};
use nalgebra::{Matrix3, Point3, Vector3};

fn get<T: NpyElement>(name: &str) -> NpyArray<T> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/motion_numpy.npz");
    read_npz_array(p, name).unwrap()
}

fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 1e-6 * want.abs().max(1.0),
        "{what}: {got} vs {want}"
    );
}

#[test]
fn derivatives_equal_np_gradient() {
    let want = get::<f64>("kinematics/acc_jerk");
    for k in 0..3 {
        let x: Vec<Vector3<f64>> = get::<f64>(&format!("traj{k}"))
            .data()
            .chunks_exact(3)
            .map(Vector3::from_column_slice)
            .collect();
        close(
            mean_acceleration(&x, 20.0).unwrap(),
            want.data()[2 * k],
            "acc",
        );
        close(mean_jerk(&x, 20.0).unwrap(), want.data()[2 * k + 1], "jerk");
    }
    let rot: Vec<Matrix3<f32>> = get::<f32>("rot")
        .data()
        .chunks_exact(9)
        .map(Matrix3::from_row_slice)
        .collect();
    let (acc, jerk) = angular_acceleration_and_jerk(&rot, 20.0).unwrap();
    let want = get::<f64>("kinematics/angular");
    // float32 rotations: the relative rotation of neighbours carries ~1e-7 rad of rounding,
    // amplified by fps and the differences.
    assert!(
        (acc - want.data()[0]).abs() <= 1e-4 * want.data()[0],
        "{acc} vs {:?}",
        want.data()
    );
    assert!(
        (jerk - want.data()[1]).abs() <= 1e-4 * want.data()[1],
        "{jerk} vs {:?}",
        want.data()
    );
}

#[test]
fn diversity_equals_scipy_pdist() {
    let x = get::<f32>("div/x");
    let rows: Vec<&[f32]> = x.data().chunks_exact(15 * 42 * 3).collect();
    let want = get::<f64>("div/od_sd");
    close(pairwise_diversity(&rows, 15).unwrap(), want.data()[0], "OD");
    let groups = vec![rows[..3].to_vec(), rows[3..].to_vec()];
    close(sample_diversity(&groups, 15).unwrap(), want.data()[1], "SD");
}

#[test]
fn phy_equals_trimesh_on_feasible_lost_contact_and_below_ground_sequences() {
    let bv: Vec<Point3<f32>> = get::<f32>("box_vertices")
        .data()
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect();
    let bf: Vec<[u32; 3]> = get::<f64>("box_faces")
        .data()
        .chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect();
    let object = ObjectMesh::new(bv, bf).unwrap();
    for k in 0..3 {
        let joints = get::<f32>(&format!("phy{k}/joints"));
        let r = get::<f32>(&format!("phy{k}/r"));
        let t = get::<f32>(&format!("phy{k}/t"));
        let want_d = get::<f64>(&format!("phy{k}/distances"));
        let n = t.data().len() / 3;
        let mut dists = Vec::new();
        let mut heights = Vec::new();
        for f in 0..n {
            let pose = ObjectPose::from_column_rotation(
                &Matrix3::from_row_slice(&r.data()[9 * f..9 * f + 9]),
                Vector3::from_column_slice(&t.data()[3 * f..3 * f + 3]),
            );
            let j: Vec<Point3<f32>> = joints.data()[f * 126..(f + 1) * 126]
                .chunks_exact(3)
                .map(|c| Point3::new(c[0], c[1], c[2]))
                .collect();
            let d = joint_distances(&object, &pose, &j, SignMode::Signed).unwrap();
            for (a, b) in d.iter().zip(&want_d.data()[f * 42..(f + 1) * 42]) {
                assert!(
                    (f64::from(*a) - b).abs() < 1e-6,
                    "phy{k} frame {f}: {a} vs {b}"
                );
            }
            heights.push(
                object
                    .vertices()
                    .iter()
                    .map(|p| pose.transform_point(p).z)
                    .fold(f32::INFINITY, f32::min),
            );
            dists.push(d);
        }
        let frames: Vec<FeasibilityFrame<'_>> = (0..n)
            .map(|f| FeasibilityFrame {
                joint_distances: &dists[f],
                interacting: f >= 10,
                object_min_height: heights[f],
            })
            .collect();
        let v = feasibility(&frames, 0.005, 0.0).unwrap();
        let as_idx = |a: NpyArray<f64>| a.data().iter().map(|&x| x as usize).collect::<Vec<_>>();
        assert_eq!(
            v.feasible,
            get::<f64>(&format!("phy{k}/verdict")).data()[0] > 0.5
        );
        assert_eq!(
            v.frames_without_contact,
            as_idx(get(&format!("phy{k}/without")))
        );
        assert_eq!(v.frames_below_ground, as_idx(get(&format!("phy{k}/below"))));
    }
}

#[test]
fn fde_and_ge_equal_numpy() {
    let v3 = |n: &str| Vector3::from_column_slice(get::<f32>(n).data()).cast::<f64>();
    let want = get::<f64>("ablation/fde_ge");
    let fde =
        final_displacement_error(&[v3("ablation/gen_last")], &[v3("ablation/ref_last")]).unwrap();
    close(fde, want.data()[0], "FDE");
    let pts = |n: &str| -> Vec<Point3<f32>> {
        get::<f32>(n)
            .data()
            .chunks_exact(3)
            .map(|c| Point3::new(c[0], c[1], c[2]))
            .collect()
    };
    let (g, r) = (pts("ablation/gen_joints"), pts("ablation/ref_joints"));
    let d = get::<f32>("ablation/ref_dist");
    let hands: Vec<HandAtTransition<'_>> = (0..2)
        .map(|h| HandAtTransition {
            generated: &g[21 * h..21 * h + 21],
            reference: &r[21 * h..21 * h + 21],
            reference_distances: &d.data()[21 * h..21 * h + 21],
        })
        .collect();
    close(grasp_error(&hands, 0.01).unwrap(), want.data()[1], "GE");
}

#[test]
fn identical_frames_decoded_from_6d_have_zero_angular_velocity_not_nan() {
    // A padded sequence repeats its last frame; a Gram–Schmidt-decoded float32 rotation times
    // its own transpose can have a trace just above 3, where acos((tr − 1) / 2) is NaN.
    use flowhoi_hoi_repr::rotation::{Rot6d, rotmat_from_rot6d};
    let r = rotmat_from_rot6d(&Rot6d([
        0.7949191,
        0.60106146,
        -0.08263632,
        -0.60658485,
        0.7845152,
        -0.12880503,
    ]));
    let w = flowhoi_metrics::kinematics::angular_velocity(&[r; 6], 20.0).unwrap();
    assert!(w.iter().all(|v| v.norm() < 1e-12), "{w:?}");
    let (acc, jerk) =
        flowhoi_metrics::kinematics::angular_acceleration_and_jerk(&[r; 6], 20.0).unwrap();
    assert!(acc.abs() < 1e-9 && jerk.abs() < 1e-6);
}
