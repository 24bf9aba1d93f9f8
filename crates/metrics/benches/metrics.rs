//! Physical-metric benchmark: one hand frame (the embedded hand's closed mesh, 779 vertices)
//! against a 5120-face object in contact.
//!
//! ```text
//! cargo bench -p flowhoi-metrics --bench metrics
//! python3 scripts/compare_trimesh_metrics.py   # trimesh on the same meshes and pose
//! ```
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{NpyArray, read_npz_array, write_npz};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_mano::embedded::embedded_hand;
use flowhoi_mano::{HandParams, HandPose};
use flowhoi_metrics::physical::{PhysicalConfig, frame_physical, mesh_area};
use nalgebra::{Point3, Vector3};

fn physical(c: &mut Criterion) {
    let fx = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../hoi-repr/tests/fixtures/sdf_trimesh.npz");
    let get = |n: &str| -> NpyArray<f32> { read_npz_array(&fx, n).unwrap() };
    let ov: Vec<Point3<f32>> = get("vertices")
        .data()
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect();
    let of: Vec<[u32; 3]> = get("faces")
        .data()
        .chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect();
    let object = ObjectMesh::new(ov.clone(), of.clone()).unwrap();
    let hand = embedded_hand(Hand::Right);
    // The mean grasp pressed deep into the object (about 100 cm³ of overlap).
    let out = hand
        .forward(
            &HandParams::new(HandPose::Pca(vec![0.0; 24])).transl(Vector3::new(-0.09, 0.02, 0.0)),
        )
        .unwrap();
    let (hv, hf) = out.closed_mesh(hand);
    let area = mesh_area(&hv, &hf);
    let config = PhysicalConfig::default();
    // The same meshes for the trimesh side.
    let flat = |p: &[Point3<f32>]| {
        NpyArray::new(
            vec![p.len(), 3],
            p.iter().flat_map(|q| [q.x, q.y, q.z]).collect(),
        )
        .unwrap()
    };
    let faces = |f: &[[u32; 3]]| {
        NpyArray::new(
            vec![f.len(), 3],
            f.iter().flat_map(|t| t.map(|i| i as f32)).collect(),
        )
        .unwrap()
    };
    let out_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/metrics_bench_frame.npz");
    write_npz(
        &out_path,
        &[
            ("hand_vertices", &flat(&hv)),
            ("hand_faces", &faces(&hf)),
            ("object_vertices", &flat(&ov)),
            ("object_faces", &faces(&of)),
        ],
    )
    .unwrap();
    let m = frame_physical(
        &ObjectMesh::new(hv.clone(), hf.clone()).unwrap(),
        area,
        &object,
        &ObjectPose::identity(),
        &config,
    )
    .unwrap();
    eprintln!(
        "bench frame: IV {:.3} cm3, ID {:.3} cm, CR {:.3}",
        m.iv_cm3, m.id_cm, m.cr
    );
    c.bench_function("physical_frame_779_vertices_5120_faces", |b| {
        b.iter(|| {
            let h = ObjectMesh::new(hv.clone(), hf.clone()).unwrap();
            frame_physical(
                black_box(&h),
                area,
                &object,
                &ObjectPose::identity(),
                &config,
            )
            .unwrap()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = physical
}
criterion_main!(benches);
