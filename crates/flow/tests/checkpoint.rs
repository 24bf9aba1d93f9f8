//! Released checkpoint formats: PyTorch `.pt` (ZIP and legacy) and `args.json`.

use flowhoi_flow::dit::{DitConfig, HoiDit, PoseCondType};
use flowhoi_flow::weights::WeightMap;

use crate::common::{device, fixture_dir};

fn local(name: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

#[test]
fn pt_files_hold_the_same_tensors_as_safetensors() {
    let st =
        WeightMap::from_safetensors(fixture_dir("A_base_dit").join("weights.safetensors")).unwrap();
    for file in ["tiny_model.pt", "tiny_model_legacy.pt"] {
        let pt = WeightMap::from_pt(local(file)).unwrap();
        assert_eq!(
            pt.keys().collect::<Vec<_>>(),
            st.keys().collect::<Vec<_>>(),
            "{file}"
        );
        for k in st.keys() {
            assert_eq!(pt.get(k), st.get(k), "{file}: {k}");
        }
    }
}

#[test]
fn args_json_builds_the_fixture_model() {
    let config = DitConfig::from_args_json(local("args.json")).unwrap();
    assert_eq!(config.n_feats, 117);
    assert_eq!(
        (
            config.latent_dim,
            config.ff_size,
            config.layers,
            config.heads
        ),
        (32, 64, 2, 2)
    );
    assert_eq!(
        (config.pose_cond_type, config.grasp_frame, config.bps_hidden),
        (PoseCondType::Full, 3, 8)
    );
    let w = WeightMap::from_pt(local("tiny_model.pt")).unwrap();
    config.check_against(&w).unwrap();
    HoiDit::from_weights(&config, w.clone(), &device()).unwrap();
    let mut wrong = config.clone();
    wrong.layers = 3;
    wrong.ff_size = 128;
    let e = wrong.check_against(&w).unwrap_err().to_string();
    assert!(
        e.contains("ff_size: options say 128, checkpoint has 64")
            && e.contains("layers: options say 3, checkpoint has 2"),
        "{e}"
    );
}

/// A 1.6 KB `.pt` whose tensor is one float viewed with stride 0 as 10⁹ values
/// (`scripts/make_hostile_fixtures.py`): refused before the 4 GB gather, naming the tensor.
#[test]
fn a_stride_zero_view_larger_than_its_file_is_refused() {
    let e = WeightMap::from_pt(local("hostile/expanded.pt")).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("weight") && msg.contains("1000000000") && msg.contains("more than the file"),
        "{msg}"
    );
}
