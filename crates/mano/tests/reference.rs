use std::path::PathBuf;

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::npy::{NpyArray, read_npz_array};
use flowhoi_mano::load::LoadOptions;
use flowhoi_mano::{Error, HandModel, HandParams, HandPose};
use nalgebra::{Point3, Vector3};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn get(name: &str) -> Vec<f64> {
    let a: NpyArray<f64> = read_npz_array(fixture("expected.npz"), name).unwrap();
    a.into_data()
}

fn max_err(got: &[Point3<f32>], want: &[f64]) -> f64 {
    got.iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .zip(want)
        .map(|(g, w)| (f64::from(g) - w).abs())
        .fold(0.0, f64::max)
}

fn models() -> [(Hand, HandModel, &'static str); 3] {
    let o = LoadOptions::default();
    [
        (
            Hand::Right,
            HandModel::from_pkl(fixture("MANO_RIGHT.pkl"), Hand::Right, &o).unwrap(),
            "pkl f64",
        ),
        (
            Hand::Left,
            HandModel::from_pkl(fixture("MANO_LEFT.pkl"), Hand::Left, &o).unwrap(),
            "pkl f32",
        ),
        (
            Hand::Right,
            HandModel::from_npz(fixture("mano_right.npz"), Hand::Right, &o).unwrap(),
            "npz",
        ),
    ]
}

#[test]
fn forward_matches_smplx_to_a_micrometre() {
    let models = models();
    let mut checked = 0;
    for case in 0..8 {
        let p = |k: &str| get(&format!("case{case}/{k}"));
        let meta = p("meta");
        let side = if meta[0] == 1.0 {
            Hand::Right
        } else {
            Hand::Left
        };
        let n_pca = meta[1] as usize;
        let flat = meta[2] == 1.0;
        let f32s = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|x| x as f32).collect() };
        let pose = f32s(p("pose"));
        let pose = if n_pca == 0 {
            HandPose::AxisAngle(pose.try_into().unwrap())
        } else {
            HandPose::Pca(pose)
        };
        let betas: [f32; 10] = f32s(p("betas")).try_into().unwrap();
        let params = HandParams::new(pose)
            .betas(betas)
            .flat_hand_mean(flat)
            .global_orient(Vector3::from_vec(f32s(p("global_orient"))))
            .transl(Vector3::from_vec(f32s(p("transl"))));
        for (model_side, model, what) in &models {
            if *model_side != side {
                continue;
            }
            let out = model.forward(&params).unwrap();
            // The npz copy holds the right model in float32, so it is 1e-6-close only where the
            // float64 pickle is; both must hold the micrometre bound against smplx's float64 run.
            let (ev, ej, ej21) = (
                max_err(&out.vertices, &p("vertices")),
                max_err(&out.joints, &p("joints")),
                max_err(&out.joints21, &p("joints21")),
            );
            eprintln!(
                "case {case} ({what}): max error vertices {ev:.2e} m, joints {ej:.2e} m, joints21 {ej21:.2e} m"
            );
            assert!(
                ev <= 1e-6 && ej <= 1e-6 && ej21 <= 1e-6,
                "case {case} ({what}, pca {n_pca}, flat {flat}): vertices {ev:e}, joints {ej:e}, joints21 {ej21:e}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 12);
}

#[test]
fn pickle_and_npz_hold_the_same_model() {
    let [(_, pkl, _), _, (_, npz, _)] = models();
    // The npz is the float32 cast of the float64 pickle.
    for (a, b) in pkl.v_template().iter().zip(npz.v_template()) {
        assert_eq!(*a, *b);
    }
    assert_eq!(pkl.faces(), npz.faces());
    assert_eq!(pkl.parents(), npz.parents());
    assert_eq!(pkl.j_regressor_dense(), npz.j_regressor_dense());
}

#[test]
fn left_shapedirs_fix_negates_x_of_the_shape_blend() {
    let o = LoadOptions::default();
    let plain = HandModel::from_pkl(fixture("MANO_LEFT.pkl"), Hand::Left, &o).unwrap();
    let fixed = HandModel::from_pkl(
        fixture("MANO_LEFT.pkl"),
        Hand::Left,
        &o.fix_left_shapedirs(true),
    )
    .unwrap();
    let mut betas = [0.0f32; 10];
    betas[0] = 2.0;
    let p = HandParams::new(HandPose::AxisAngle([0.0; 45]))
        .betas(betas)
        .flat_hand_mean(true);
    let zero = plain
        .forward(&HandParams::new(HandPose::AxisAngle([0.0; 45])).flat_hand_mean(true))
        .unwrap();
    let (a, b) = (plain.forward(&p).unwrap(), fixed.forward(&p).unwrap());
    // The rest template is unchanged; x offsets of the shape blend flip sign, y and z do not.
    let i = 100;
    let (da, db) = (
        a.vertices[i] - zero.vertices[i],
        b.vertices[i] - zero.vertices[i],
    );
    assert!(da.x.abs() > 1e-4);
    assert!((da.x + db.x).abs() < 1e-6 && (da.y - db.y).abs() < 1e-6 && (da.z - db.z).abs() < 1e-6);
    // Ignored for right hands.
    let r1 = HandModel::from_pkl(fixture("MANO_RIGHT.pkl"), Hand::Right, &o).unwrap();
    let r2 = HandModel::from_pkl(
        fixture("MANO_RIGHT.pkl"),
        Hand::Right,
        &o.fix_left_shapedirs(true),
    )
    .unwrap();
    assert_eq!(r1, r2);
}

#[test]
fn malformed_files_are_typed_errors_with_keys_and_offsets() {
    let bytes = std::fs::read(fixture("MANO_RIGHT.pkl")).unwrap();
    let o = LoadOptions::default();
    let path = std::path::Path::new("MANO_RIGHT.pkl");
    // Truncated.
    let e =
        HandModel::from_pkl_bytes(path, &bytes[..bytes.len() / 2], Hand::Right, &o).unwrap_err();
    assert!(matches!(e, Error::Pickle { .. }), "{e}");
    // An opcode outside the subset (protocol 4 FRAME is fine; 0xff is nothing).
    let mut bad = bytes.clone();
    bad[2] = 0xff;
    assert!(matches!(
        HandModel::from_pkl_bytes(path, &bad, Hand::Right, &o),
        Err(Error::UnsupportedOpcode {
            opcode: 0xff,
            offset: 2,
            ..
        })
    ));
    // A renamed key is a missing key.
    let renamed = replace(&bytes, b"\x0ahands_mean", b"\x0ahands_meaX");
    match HandModel::from_pkl_bytes(path, &renamed, Hand::Right, &o) {
        Err(Error::MissingKey { key, .. }) => assert_eq!(key, "hands_mean"),
        other => panic!("{other:?}"),
    }
    // A NaN in the data names the key.
    let npz_path = fixture("mano_right.npz");
    let model = HandModel::from_npz(&npz_path, Hand::Right, &o).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nan.npz");
    let mut arrays: Vec<(String, NpyArray<f64>)> =
        flowhoi_hoi_repr::npy::read_npz(&npz_path).unwrap();
    for (k, a) in &mut arrays {
        if k == "weights" {
            let mut d = a.data().to_vec();
            d[17] = f64::NAN;
            *a = NpyArray::new(a.shape().to_vec(), d).unwrap();
        }
    }
    let refs: Vec<(&str, &NpyArray<f64>)> = arrays.iter().map(|(k, a)| (k.as_str(), a)).collect();
    flowhoi_hoi_repr::npy::write_npz(&out, &refs).unwrap();
    match HandModel::from_npz(&out, Hand::Right, &o) {
        Err(Error::NonFinite { what, index: 17 }) => assert_eq!(what, "weights"),
        other => panic!("{other:?}"),
    }
    // A wrong shape names the key.
    let refs: Vec<(&str, &NpyArray<f64>)> = arrays
        .iter()
        .filter(|(k, _)| k != "hands_mean")
        .map(|(k, a)| (k.as_str(), a))
        .collect();
    let short = NpyArray::new(vec![44], vec![0.0; 44]).unwrap();
    let mut refs = refs;
    refs.push(("hands_mean", &short));
    flowhoi_hoi_repr::npy::write_npz(&out, &refs).unwrap();
    match HandModel::from_npz(&out, Hand::Right, &o) {
        Err(Error::ShapeMismatch { what, .. }) => assert_eq!(what, "hands_mean"),
        other => panic!("{other:?}"),
    }
    drop(model);
}

fn replace(hay: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
    let at = hay
        .windows(from.len())
        .position(|w| w == from)
        .unwrap_or_else(|| panic!("pattern not found"));
    let mut out = hay.to_vec();
    out[at..at + from.len()].copy_from_slice(to);
    out
}
