//! Signed distances against trimesh's `proximity.signed_distance`.

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{NpyArray, read_npz_array};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};
use nalgebra::{Matrix3, Point3, Vector3};

use crate::common::local_fixture;

pub fn load() -> (ObjectMesh, ObjectPose, Vec<Point3<f32>>, Vec<f64>) {
    let path = local_fixture("sdf_trimesh.npz");
    let get = |name: &str| -> NpyArray<f32> { read_npz_array(&path, name).unwrap() };
    let v = get("vertices");
    let f = get("faces");
    let verts = v
        .data()
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect();
    let faces = f
        .data()
        .chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect();
    let r = get("world_r_obj");
    let r = Matrix3::from_row_slice(r.data());
    let t = get("world_t_obj");
    let pose = ObjectPose::from_column_rotation(&r, Vector3::from_row_slice(t.data()));
    let pts = get("points")
        .data()
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect();
    let want: NpyArray<f64> = read_npz_array(&path, "trimesh_signed_distance").unwrap();
    (
        ObjectMesh::new(verts, faces).unwrap(),
        pose,
        pts,
        want.into_data(),
    )
}

#[test]
fn signed_distances_equal_trimesh() {
    let (mesh, pose, pts, want) = load();
    assert!(mesh.is_watertight());
    let got = joint_distances(&mesh, &pose, &pts, SignMode::Signed).unwrap();
    let mut worst = 0.0f64;
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        // trimesh is positive inside; flowhoi is negative inside.
        let err = (f64::from(*g) + w).abs();
        assert!(err <= 1e-5, "point {i}: flowhoi {g}, trimesh {w}");
        worst = worst.max(err);
    }
    assert!(want.iter().any(|w| *w > 0.0) && want.iter().any(|w| *w < 0.0));
    eprintln!(
        "max |flowhoi − (−trimesh)| = {worst:e} m over {} points",
        got.len()
    );
}
