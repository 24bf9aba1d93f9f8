//! The outputs read back: the .glb by the gltf crate and skinned by the glTF rules against
//! MANO, the PNG decoded, and no files on bad input.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use flowhoi_export::decode::decode;
use flowhoi_export::glb::glb_bytes;
use flowhoi_export::sheet::{SheetConfig, png_bytes, render_sheet};
use flowhoi_export::write_all;
use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::rotation::{rot6d_from_rotmat, rotmat_from_axis_angle};
use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
use flowhoi_mano::embedded::embedded_hand;
use nalgebra::{Matrix4, Point3, Quaternion, UnitQuaternion, Vector3};

fn sequence(frames: usize) -> HoiSequence {
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, frames).unwrap();
    for t in 0..frames {
        let s = t as f32 / frames as f32;
        let mut f = seq.frame_mut(t).unwrap();
        for (k, h) in Hand::BOTH.into_iter().enumerate() {
            let sg = if k == 0 { -1.0 } else { 1.0 };
            f.set_wrist_position(h, Vector3::new(sg * (0.2 - 0.1 * s), -0.15, 0.8 + 0.05 * s));
            let r = rotmat_from_axis_angle(&Vector3::new(0.3 * s, sg * 0.4, 1.0 - s));
            f.set_orientation_6d(h, &rot6d_from_rotmat(&r));
            let pca: Vec<f32> = (0..24)
                .map(|i| ((i * 5 + k) % 7) as f32 * 0.2 * s - 0.3)
                .collect();
            f.set_pose_pca(h, &pca).unwrap();
        }
        let r = rotmat_from_axis_angle(&Vector3::new(0.0, 0.5 * s, 0.2));
        f.set_object_pose(&ObjectPose::from_column_rotation(
            &r,
            Vector3::new(0.0, 0.0, 0.8 + 0.1 * s),
        ))
        .unwrap();
    }
    seq
}

fn cube() -> ObjectMesh {
    let (v, f) = unit_cube();
    ObjectMesh::new(v.iter().map(|p| p * 0.08).collect(), f).unwrap()
}

#[test]
fn the_glb_reads_back_and_skins_to_the_mano_vertices() {
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let seq = sequence(12);
    let dec = decode(&seq, l, r).unwrap();
    let bytes = glb_bytes(&dec, [l, r], &cube(), 20.0).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    assert_eq!(g.skins().count(), 2);
    let anim = g.animations().next().unwrap();
    assert_eq!(anim.channels().count(), 2 * 17 + 2);
    // Local TRS of every node at frame k, from the animation where it is driven.
    let k = 7;
    let mut trs: Vec<(Vector3<f32>, UnitQuaternion<f32>)> = g
        .nodes()
        .map(|n| {
            let (t, q, _) = n.transform().decomposed();
            (
                Vector3::from(t),
                UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
            )
        })
        .collect();
    for ch in anim.channels() {
        let node = ch.target().node().index();
        let rd = ch.reader(|_| Some(blob));
        let times: Vec<f32> = rd.read_inputs().unwrap().collect();
        assert_eq!(times.len(), 12);
        assert!((times[k] - k as f32 / 20.0).abs() < 1e-6);
        match rd.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(mut it) => {
                trs[node].0 = Vector3::from(it.nth(k).unwrap())
            }
            gltf::animation::util::ReadOutputs::Rotations(rot) => {
                let q = rot.into_f32().nth(k).unwrap();
                trs[node].1 =
                    UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
            }
            _ => panic!("unexpected channel"),
        }
    }
    let local: Vec<Matrix4<f32>> = trs
        .iter()
        .map(|(t, q)| Matrix4::new_translation(t) * q.to_homogeneous())
        .collect();
    let mut parent = vec![None; local.len()];
    for n in g.nodes() {
        for c in n.children() {
            parent[c.index()] = Some(n.index());
        }
    }
    let world = |mut i: usize| {
        let mut m = local[i];
        while let Some(p) = parent[i] {
            m = local[p] * m;
            i = p;
        }
        m
    };
    let mut worst = 0.0f32;
    for (h, skin) in g.skins().enumerate() {
        let ibm: Vec<Matrix4<f32>> = skin
            .reader(|_| Some(blob))
            .read_inverse_bind_matrices()
            .unwrap()
            .map(|m| Matrix4::from_fn(|r, c| m[c][r]))
            .collect();
        let joints: Vec<Matrix4<f32>> = skin
            .joints()
            .zip(&ibm)
            .map(|(j, b)| world(j.index()) * b)
            .collect();
        let mesh = g.meshes().nth(h).unwrap();
        let prim = mesh.primitives().next().unwrap();
        let rd = prim.reader(|_| Some(blob));
        let pos: Vec<[f32; 3]> = rd.read_positions().unwrap().collect();
        let js: Vec<[u16; 4]> = rd.read_joints(0).unwrap().into_u16().collect();
        let ws: Vec<[f32; 4]> = rd.read_weights(0).unwrap().into_f32().collect();
        for (i, p) in pos.iter().enumerate() {
            let mut m = Matrix4::zeros();
            for c in 0..4 {
                m += joints[js[i][c] as usize] * ws[i][c];
            }
            let v = m.transform_point(&Point3::from(*p));
            worst = worst.max((v - dec.hands[h].vertices[k][i]).norm());
        }
    }
    // Exact up to rounding: the embedded hand has at most four influences per vertex and no
    // pose blend shapes.
    assert!(worst < 1e-5, "skinned glTF vs MANO: {worst} m");
    // The object node carries the pose of frame k.
    let obj = g
        .nodes()
        .find(|n| n.name() == Some("object"))
        .unwrap()
        .index();
    let p = world(obj).transform_point(&Point3::new(0.04, 0.04, 0.04));
    let q = dec.object_vertices(
        &ObjectMesh::new(
            vec![
                Point3::new(0.04, 0.04, 0.04),
                Point3::new(0.05, 0.04, 0.04),
                Point3::new(0.04, 0.05, 0.04),
            ],
            vec![[0, 1, 2]],
        )
        .unwrap(),
        k,
    )[0];
    assert!((p - q).norm() < 1e-5);
}

#[test]
fn the_contact_sheet_shows_hands_and_object_and_is_deterministic() {
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let dec = decode(&sequence(60), l, r).unwrap();
    let cfg = SheetConfig {
        tile: 96,
        ..SheetConfig::default()
    };
    let img = render_sheet(&dec, [l.faces(), r.faces()], &cube(), &cfg).unwrap();
    assert_eq!((img.width, img.height), (4 * 96, 2 * (96 + 6)));
    let px = |p: &[u8]| (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
    let blue = img
        .rgb
        .chunks_exact(3)
        .map(px)
        .filter(|p| p.2 > p.0 + 40)
        .count();
    let skin = img
        .rgb
        .chunks_exact(3)
        .map(px)
        .filter(|p| p.0 > p.2 + 40 && p.0 > 80 && p.1 < p.0)
        .count();
    assert!(
        blue > 500 && skin > 500,
        "object {blue} px, hands {skin} px"
    );
    let png = png_bytes(&img).unwrap();
    let dec_png = png::Decoder::new(std::io::Cursor::new(&png))
        .read_info()
        .unwrap();
    assert_eq!(dec_png.info().width as usize, img.width);
    assert_eq!(
        png,
        png_bytes(&render_sheet(&dec, [l.faces(), r.faces()], &cube(), &cfg).unwrap()).unwrap()
    );
}

#[test]
fn all_outputs_are_written_and_bad_input_writes_nothing() {
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let dir = tempfile::tempdir().unwrap();
    let cfg = SheetConfig {
        tile: 64,
        ..SheetConfig::default()
    };
    let out = write_all(
        dir.path(),
        "seq",
        &sequence(20),
        [l, r],
        &cube(),
        20.0,
        &cfg,
    )
    .unwrap();
    for p in [&out.npz, &out.glb, &out.png] {
        assert!(p.exists(), "{}", p.display());
    }
    let v = flowhoi_hoi_repr::npy::read_npz_array::<f32>(&out.npz, "right_vertices").unwrap();
    assert_eq!(v.shape(), [20, 778, 3]);
    let mut bad = sequence(20);
    bad.as_mut_slice()[117 * 3 + 5] = f32::NAN;
    let dir2 = tempfile::tempdir().unwrap();
    let e = write_all(dir2.path(), "seq", &bad, [l, r], &cube(), 20.0, &cfg).unwrap_err();
    assert!(e.to_string().contains("frame 3"), "{e}");
    assert_eq!(std::fs::read_dir(dir2.path()).unwrap().count(), 0);
    assert!(
        write_all(
            dir2.path(),
            "../x",
            &sequence(2),
            [l, r],
            &cube(),
            20.0,
            &cfg
        )
        .is_err()
    );
}

#[test]
fn glb_bytes_refuses_what_is_not_finite_or_not_as_long_as_the_sequence() {
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let good = decode(&sequence(4), l, r).unwrap();
    let err = |r: flowhoi_export::Result<Vec<u8>>| match r {
        Ok(_) => panic!("a .glb was written"),
        Err(e) => e.to_string(),
    };
    assert!(glb_bytes(&good, [l, r], &cube(), 20.0).is_ok());
    let mut d = good.clone();
    d.hands[1].params[2].transl.y = f32::NAN;
    let e = err(glb_bytes(&d, [l, r], &cube(), 20.0));
    assert!(
        e.to_string().contains("right wrist translation at frame 2"),
        "{e}"
    );
    let mut d = good.clone();
    d.hands[0].fullpose[3][7] = f32::INFINITY;
    let e = err(glb_bytes(&d, [l, r], &cube(), 20.0));
    assert!(
        e.to_string().contains("left pose value 7 at frame 3"),
        "{e}"
    );
    let mut d = good.clone();
    d.object_translation[1].x = f32::NEG_INFINITY;
    let e = err(glb_bytes(&d, [l, r], &cube(), 20.0));
    assert!(e.to_string().contains("object pose at frame 1"), "{e}");
    let mut d = good.clone();
    d.object_rotation.pop();
    let e = err(glb_bytes(&d, [l, r], &cube(), 20.0));
    assert!(e.to_string().contains("3 frames in a sequence of 4"), "{e}");
    assert!(glb_bytes(&good, [l, r], &cube(), f32::INFINITY).is_err());
}

#[test]
fn histograms_draw_titles_bars_and_labels() {
    use flowhoi_export::plot::{Series, histograms, short_number};
    assert_eq!(short_number(0.0123456), "0.0123");
    assert_eq!(short_number(123.456), "123.46");
    assert_eq!(short_number(1.5e-7), "1.5E-7");
    let s = vec![
        Series {
            title: "IV CM3".into(),
            values: (0..100).map(|i| f64::from(i % 17)).collect(),
        },
        Series {
            title: "EMPTY".into(),
            values: vec![f64::NAN],
        },
    ];
    let img = histograms(&s).unwrap();
    assert_eq!((img.width, img.height), (3 * 360, 220));
    let px = |x: usize, y: usize| &img.rgb[(y * img.width + x) * 3..(y * img.width + x) * 3 + 3];
    // Bars (blue) in the first panel, none in the second; dark text in both titles.
    let blue = |x0: usize, x1: usize| {
        (x0..x1)
            .flat_map(|x| (40..180).map(move |y| (x, y)))
            .filter(|&(x, y)| px(x, y) == [60, 110, 200])
            .count()
    };
    assert!(blue(40, 340) > 1000);
    assert_eq!(blue(400, 700), 0);
    let dark = |x0: usize| {
        (x0..x0 + 100)
            .flat_map(|x| (10..24).map(move |y| (x, y)))
            .filter(|&(x, y)| px(x, y) == [40, 40, 40])
            .count()
    };
    assert!(dark(12) > 50 && dark(372) > 50);
    assert!(histograms(&[]).is_err());
}

/// A write that fails keeps its cause as the error's source and names the path.
#[test]
fn write_errors_keep_their_cause_and_name_the_path() {
    use std::error::Error as _;
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let dir = tempfile::tempdir().unwrap();
    let cfg = SheetConfig {
        tile: 32,
        ..SheetConfig::default()
    };
    // The output directory's place is taken by a file: it cannot be created.
    let blocked = dir.path().join("taken");
    std::fs::write(&blocked, b"a file").unwrap();
    let out = blocked.join("sub");
    let e = write_all(&out, "seq", &sequence(4), [l, r], &cube(), 20.0, &cfg).unwrap_err();
    assert!(
        matches!(&e, flowhoi_export::Error::Io { path, .. } if *path == out),
        "{e:?}"
    );
    assert!(
        e.source().is_some_and(|s| s.is::<std::io::Error>()),
        "{e:?}"
    );
    assert!(e.to_string().contains("taken"), "{e}");
    // A PNG into a directory that is not there: the hoi-repr error (with the path) is the
    // source.
    let img = render_sheet(
        &decode(&sequence(4), l, r).unwrap(),
        [l.faces(), r.faces()],
        &cube(),
        &cfg,
    )
    .unwrap();
    let png = dir.path().join("missing").join("a.png");
    let e = flowhoi_export::sheet::write_png(&png, &img).unwrap_err();
    assert!(matches!(e, flowhoi_export::Error::Write(_)), "{e:?}");
    assert!(e.source().is_some(), "{e:?}");
    assert!(e.to_string().contains("a.png"), "{e}");
    assert!(!png.exists());
}
