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

#[test]
fn fixtures_are_pickled_the_way_the_official_files_are() {
    use flowhoi_mano::pickle::{Obj, Pickle};
    for name in ["MANO_RIGHT.pkl", "MANO_LEFT.pkl"] {
        let bytes = std::fs::read(fixture(name)).unwrap();
        let p = Pickle::parse(&fixture(name), &bytes).unwrap();
        let d = p.str_dict(p.root()).unwrap();
        let mut keys: Vec<&str> = d.iter().map(|(k, _)| *k).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "J",
                "J_regressor",
                "bs_style",
                "bs_type",
                "f",
                "hands_coeffs",
                "hands_components",
                "hands_mean",
                "kintree_table",
                "posedirs",
                "shapedirs",
                "v_template",
                "weights"
            ]
        );
        let id = |k: &str| d.iter().find(|(n, _)| *n == k).unwrap().1;
        let (class, _, state) = p.class_of(id("shapedirs")).unwrap();
        assert_eq!(class, "chumpy.reordering.Select", "{name}");
        let st = p.str_dict(state.unwrap()).unwrap();
        let a = st.iter().find(|(k, _)| *k == "a").unwrap().1;
        assert_eq!(p.class_of(a).unwrap().0, "chumpy.ch.Ch");
        assert_eq!(p.dense("a", a).unwrap().shape, [778, 3, 20]);
        assert_eq!(
            p.dense("shapedirs", id("shapedirs")).unwrap().shape,
            [778, 3, 10]
        );
        assert!(
            p.class_of(id("J_regressor"))
                .unwrap()
                .0
                .ends_with("csc_matrix")
        );
        assert!(matches!(p.get(id("bs_type")), Obj::Str(s) if s == "lrotmin"));
        // Protocol 2, naming exactly the official files' seven globals.
        assert_eq!(&bytes[..2], b"\x80\x02");
        assert_eq!(
            p.globals(),
            [
                "__builtin__.set",
                "chumpy.ch.Ch",
                "chumpy.reordering.Select",
                "numpy.core.multiarray._reconstruct",
                "numpy.dtype",
                "numpy.ndarray",
                "scipy.sparse.csc.csc_matrix"
            ]
        );
    }
}

#[test]
fn chumpy_objects_evaluate_as_chumpy_does() {
    use flowhoi_mano::pickle::Pickle;
    let path = fixture("chumpy_small.pkl");
    let bytes = std::fs::read(&path).unwrap();
    let p = Pickle::parse(&path, &bytes).unwrap();
    let d = p.str_dict(p.root()).unwrap();
    for (key, id) in &d {
        if *key == "add" {
            match p.dense(key, *id) {
                Err(Error::UnsupportedValue { reason, .. }) => {
                    assert!(reason.contains("chumpy.ch_ops.add"), "{reason}")
                }
                other => panic!("{other:?}"),
            }
            continue;
        }
        let want: NpyArray<f64> =
            read_npz_array(fixture("chumpy_small_expected.npz"), key).unwrap();
        let got = p.dense(key, *id).unwrap();
        assert_eq!(got.shape, want.shape(), "{key}");
        assert_eq!(got.data, want.data(), "{key}");
    }
    assert_eq!(d.len(), 5);
}

#[test]
fn smplx_keyword_arguments_give_smplx_hands() {
    use flowhoi_mano::smplx::SmplxMano;
    let o = LoadOptions::default();
    let right = HandModel::from_pkl(fixture("MANO_RIGHT.pkl"), Hand::Right, &o).unwrap();
    let left = HandModel::from_pkl(fixture("MANO_LEFT.pkl"), Hand::Left, &o).unwrap();
    let f32s = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|x| x as f32).collect() };
    let mut axis_angle_45 = 0;
    for case in 0..6 {
        let p = |k: &str| get(&format!("smplx{case}/{k}"));
        let meta = p("meta");
        let kw = SmplxMano {
            use_pca: meta[1] == 1.0,
            num_pca_comps: meta[2] as usize,
            flat_hand_mean: meta[3] == 1.0,
        };
        let model = if meta[0] == 1.0 { &right } else { &left };
        let params = kw
            .params(
                f32s(p("betas")).try_into().unwrap(),
                Vector3::from_vec(f32s(p("global_orient"))),
                &f32s(p("hand_pose")),
                Vector3::from_vec(f32s(p("transl"))),
            )
            .unwrap();
        let out = model.forward(&params).unwrap();
        let (ev, ej) = (
            max_err(&out.vertices, &p("vertices")),
            max_err(&out.joints, &p("joints")),
        );
        eprintln!("smplx case {case} {kw:?}: vertices {ev:.2e} m, joints {ej:.2e} m");
        assert!(
            ev <= 1e-6 && ej <= 1e-6,
            "case {case} {kw:?}: {ev:e} {ej:e}"
        );
        if kw.use_pca && kw.num_pca_comps == 45 {
            axis_angle_45 += 1;
            // The trap the mapping avoids: the same 45 numbers as PCA coefficients.
            let pca = HandParams {
                pose: HandPose::Pca(f32s(p("hand_pose"))),
                ..params.clone()
            };
            let wrong = max_err(&model.forward(&pca).unwrap().vertices, &p("vertices"));
            assert!(wrong > 1e-3, "case {case}: PCA(45) is {wrong:e} m away");
        }
    }
    assert_eq!(axis_angle_45, 2);
}

#[test]
fn hand_models_read_a_mano_directory_in_both_layouts() {
    use flowhoi_mano::hands::{HandModels, HandModelsKind};
    let o = LoadOptions::default();
    let dir = tempfile::tempdir().unwrap();
    let smplx_layout = dir.path().join("mano");
    std::fs::create_dir_all(&smplx_layout).unwrap();
    for name in ["MANO_RIGHT.pkl", "MANO_LEFT.pkl"] {
        std::fs::copy(fixture(name), smplx_layout.join(name)).unwrap();
    }
    let a = HandModels::from_dir(&fixture(""), &o).unwrap();
    let b = HandModels::from_dir(dir.path(), &o).unwrap();
    assert_eq!(a.record().kind, HandModelsKind::Mano);
    assert_eq!(a.record().digest, b.record().digest);
    assert!(b.record().source.contains("mano/MANO_RIGHT.pkl"));
    assert_eq!(
        a.right(),
        &HandModel::from_pkl(fixture("MANO_RIGHT.pkl"), Hand::Right, &o).unwrap()
    );
    // Not the embedded hand: a dataset made with one refuses the other.
    let e = HandModels::embedded();
    assert!(e.record().check(a.record(), "d").is_err());
    // The left fix is recorded and changes the digest.
    let fixed = HandModels::from_dir(&fixture(""), &o.fix_left_shapedirs(true)).unwrap();
    assert!(fixed.record().fix_left_shapedirs);
    assert_ne!(fixed.record().digest, a.record().digest);
    // A .npz conversion of the same (float32) model has the same digest as its pickle.
    let conv = tempfile::tempdir().unwrap();
    a.right()
        .write_npz(conv.path().join("MANO_RIGHT.npz"))
        .unwrap();
    a.left()
        .write_npz(conv.path().join("MANO_LEFT.npz"))
        .unwrap();
    let c = HandModels::from_dir(conv.path(), &o).unwrap();
    assert_eq!(c.record().digest, a.record().digest);
}
