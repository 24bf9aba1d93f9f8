//! Benchmarks of flowhoi-hoi-repr's hot paths.
//!
//! ```text
//! cargo bench -p flowhoi-hoi-repr --bench hoi_repr
//! ```
//!
//! `signed_distances/*` runs on the same mesh and points as `scripts/compare_trimesh_sdf.py`
//! (the fixture `tests/fixtures/sdf_trimesh.npz`: 5120 faces, 21 joints × 200 frames).
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flowhoi_hoi_repr::bps::BpsBasis;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{NpyArray, read_npz_array};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::rotation::{
    axis_angle_from_rotmat_slice, rot6d_from_rotmat_slice, rotmat_from_axis_angle_slice,
    rotmat_from_rot6d_slice,
};
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};
use nalgebra::{Matrix3, Point3, Vector3};

const ROTATIONS: usize = 10_000;

/// Mesh vertices, faces, the object pose and the query points.
type SdfFixture = (
    Vec<Point3<f32>>,
    Vec<[u32; 3]>,
    ObjectPose,
    Vec<Point3<f32>>,
);

fn sdf_fixture() -> SdfFixture {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sdf_trimesh.npz");
    let get = |name: &str| -> NpyArray<f32> { read_npz_array(&path, name).unwrap() };
    let pts3 = |a: &NpyArray<f32>| -> Vec<Point3<f32>> {
        a.data()
            .chunks_exact(3)
            .map(|c| Point3::new(c[0], c[1], c[2]))
            .collect()
    };
    let faces = get("faces")
        .data()
        .chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect();
    let r = Matrix3::from_row_slice(get("world_r_obj").data());
    let t = Vector3::from_row_slice(get("world_t_obj").data());
    (
        pts3(&get("vertices")),
        faces,
        ObjectPose::from_column_rotation(&r, t),
        pts3(&get("points")),
    )
}

fn rotations(c: &mut Criterion) {
    let aa: Vec<f32> = (0..ROTATIONS * 3)
        .map(|i| ((i * 7919) % 1000) as f32 * 3e-3 - 1.5)
        .collect();
    let mut mats = vec![0.0; ROTATIONS * 9];
    rotmat_from_axis_angle_slice(&aa, &mut mats).unwrap();
    let mut d6 = vec![0.0; ROTATIONS * 6];
    rot6d_from_rotmat_slice(&mats, &mut d6).unwrap();
    let mut g = c.benchmark_group("rotations");
    g.throughput(Throughput::Elements(ROTATIONS as u64));
    let mut out9 = vec![0.0; ROTATIONS * 9];
    let mut out3 = vec![0.0; ROTATIONS * 3];
    g.bench_function("rotmat_from_rot6d_10k", |b| {
        b.iter(|| rotmat_from_rot6d_slice(black_box(&d6), &mut out9).unwrap())
    });
    g.bench_function("rotmat_from_axis_angle_10k", |b| {
        b.iter(|| rotmat_from_axis_angle_slice(black_box(&aa), &mut out9).unwrap())
    });
    g.bench_function("axis_angle_from_rotmat_10k", |b| {
        b.iter(|| axis_angle_from_rotmat_slice(black_box(&mats), &mut out3).unwrap())
    });
    g.finish();
}

fn signed_distances(c: &mut Criterion) {
    let (verts, faces, pose, points) = sdf_fixture();
    let mesh = ObjectMesh::new(verts.clone(), faces.clone()).unwrap();
    let mut g = c.benchmark_group("signed_distances");
    g.throughput(Throughput::Elements(points.len() as u64));
    g.bench_function("21x200_joints_5120_faces", |b| {
        b.iter(|| joint_distances(&mesh, &pose, black_box(&points), SignMode::Signed).unwrap())
    });
    g.bench_function("21x200_joints_5120_faces_including_mesh_build", |b| {
        b.iter(|| {
            let m = ObjectMesh::new(verts.clone(), faces.clone()).unwrap();
            joint_distances(&m, &pose, black_box(&points), SignMode::Signed).unwrap()
        })
    });
    g.finish();
}

fn bps(c: &mut Criterion) {
    let (verts, faces, _, _) = sdf_fixture();
    let mesh = ObjectMesh::new(verts.clone(), faces).unwrap();
    let basis = BpsBasis::flowhoi();
    let mut g = c.benchmark_group("bps");
    g.bench_function("encode_mesh_1024_basis_5120_faces", |b| {
        b.iter(|| basis.encode_mesh(black_box(&mesh)))
    });
    g.bench_function("encode_points_1024_basis_2562_points", |b| {
        b.iter(|| basis.encode_points(black_box(&verts)).unwrap())
    });
    g.bench_function("basis_generation", |b| b.iter(BpsBasis::flowhoi));
    g.finish();
}

criterion_group!(benches, rotations, signed_distances, bps);
criterion_main!(benches);
