//! The bodies of flowhoi's fuzz targets: each takes the fuzzer's bytes, hands them to a public
//! loader the way a user's file reaches it (from memory, or through a temporary file for the
//! loaders that take a path), and checks what a successful load promises. A loader may return
//! any error; it must never panic, hang, or allocate without bound.
//!
//! `fuzz/` (cargo fuzz, libFuzzer, nightly) calls these functions; `tests/replay.rs` feeds
//! them every committed corpus and regression input on stable, so CI replays what fuzzing
//! found without fuzzing. [`TARGETS`] lists them by name (the `fuzz/fuzz_targets/<name>.rs`
//! file and the `fuzz/corpus/<name>/` directory).
#![forbid(unsafe_code)]
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used))]

use std::cell::RefCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::npy::{NpyArray, read_npy, read_npz_array, write_npy};

/// A fuzz target: its name and its body.
pub type Target = (&'static str, fn(&[u8]));

/// Every target, by name.
pub const TARGETS: &[Target] = &[
    ("npy", npy),
    ("npz", npz),
    ("grab_npz", grab_npz),
    ("mano_pickle", mano_pickle),
    ("ply_scene", ply_scene),
    ("ply_mesh", ply_mesh),
    ("urdf", urdf),
    ("manifest", manifest),
    ("roundtrip_npy", roundtrip_npy),
    ("roundtrip_ply", roundtrip_ply),
    ("roundtrip_npz", roundtrip_npz),
    ("scene_features", scene_features),
    ("roundtrip_glb", roundtrip_glb),
    #[cfg(feature = "heavy")]
    ("safetensors", heavy::safetensors),
    #[cfg(feature = "heavy")]
    ("pt", heavy::pt),
    #[cfg(feature = "heavy")]
    ("args_json", heavy::args_json),
    #[cfg(feature = "heavy")]
    ("tokenizer", heavy::tokenizer),
    #[cfg(feature = "heavy")]
    ("t5_config", heavy::t5_config),
    #[cfg(feature = "heavy")]
    ("train_toml", heavy::train_toml),
    #[cfg(feature = "heavy")]
    ("init_state", heavy::init_state),
    #[cfg(feature = "heavy")]
    ("obj", heavy::obj),
    #[cfg(feature = "heavy")]
    ("roundtrip_safetensors", heavy::roundtrip_safetensors),
];

#[cfg(feature = "heavy")]
pub mod heavy;

thread_local! {
    static SCRATCH: RefCell<Option<PathBuf>> = const { RefCell::new(None) };
}

/// A directory of this thread's own (in `/dev/shm` where there is one: no disk writes per
/// execution), created once.
fn scratch() -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if let Some(p) = s.as_ref() {
            return p.clone();
        }
        let shm = Path::new("/dev/shm");
        let base = if shm.is_dir() {
            shm.to_path_buf()
        } else {
            std::env::temp_dir()
        };
        let p = base.join(format!(
            "flowhoi-fuzz-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        // A scratch directory that cannot be made is the machine's fault, not the input's.
        if let Err(e) = std::fs::create_dir_all(&p) {
            panic!("scratch directory {}: {e}", p.display());
        }
        *s = Some(p.clone());
        p
    })
}

/// Writes `data` to the scratch file `name` and returns its path.
fn file(name: &str, data: &[u8]) -> PathBuf {
    let p = scratch().join(name);
    if let Err(e) = std::fs::write(&p, data) {
        panic!("scratch file {}: {e}", p.display());
    }
    p
}

/// What a loaded array promises: as many values as its shape holds.
fn check_array<T>(a: &NpyArray<T>) {
    let n = a.shape().iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    assert_eq!(n, Some(a.data().len()), "shape {:?}", a.shape());
}

/// `.npy` files (motion files, statistics, BPS): f32 and f64 reads.
pub fn npy(data: &[u8]) {
    let p = file("x.npy", data);
    if let Ok(a) = read_npy::<f32>(&p) {
        check_array(&a);
    }
    if let Ok(a) = read_npy::<f64>(&p) {
        check_array(&a);
    }
}

/// Stores `entries` in a zip archive, uncompressed.
fn zip_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut z = zip::ZipWriter::new(&mut out);
        let opts =
            zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
        for (name, bytes) in entries {
            if z.start_file(*name, opts).is_err() || z.write_all(bytes).is_err() {
                return Vec::new();
            }
        }
        if z.finish().is_err() {
            return Vec::new();
        }
    }
    out.into_inner()
}

/// The structure-aware modes: the first byte chooses the file. Odd, the rest is the file as
/// it is; even, the rest becomes the entries `entries` makes of it, stored in a valid zip.
/// `None` for an empty input.
fn raw_or_zip<'a>(
    data: &'a [u8],
    entries: impl FnOnce(&'a [u8]) -> Vec<(&'static str, &'a [u8])>,
) -> Option<Vec<u8>> {
    let (&mode, rest) = data.split_first()?;
    Some(if mode % 2 == 1 {
        rest.to_vec()
    } else {
        zip_of(&entries(rest))
    })
}

/// `.npz` archives read by name (`render --motion x.npz`, released statistics). The first
/// byte chooses the shape of the input: odd, the rest is the archive as it is; even, the rest
/// is the `motion.npy` entry of a valid archive built around it, so that mutations reach the
/// array parser instead of dying on the zip directory.
pub fn npz(data: &[u8]) {
    let Some(bytes) = raw_or_zip(data, |rest| vec![("motion.npy", rest)]) else {
        return;
    };
    let p = file("x.npz", &bytes);
    if let Ok(a) = read_npz_array::<f32>(&p, "motion") {
        check_array(&a);
    }
}

/// GRAB's `.npz` (pickled object arrays inside a zip) through flowhoi-data's reader and the
/// GRAB sequence loader. Mode byte as in [`npz`]; when even, the rest is split at its `0xFF`
/// bytes into the entries of a GRAB file (`framerate.npy`, `n_frames.npy`, `object.npy`,
/// `rhand.npy`, `lhand.npy`, `table.npy`) inside a valid archive.
pub fn grab_npz(data: &[u8]) {
    const NAMES: [&str; 6] = [
        "framerate.npy",
        "n_frames.npy",
        "object.npy",
        "rhand.npy",
        "lhand.npy",
        "table.npy",
    ];
    let Some(bytes) = raw_or_zip(data, |rest| {
        NAMES.into_iter().zip(rest.split(|&b| b == 0xFF)).collect()
    }) else {
        return;
    };
    let p = file("x.npz", &bytes);
    let _ = flowhoi_data::npz::read_npz(&p);
    let _ = flowhoi_data::grab::GrabSequence::read(&p);
}

/// MANO pickles (`MANO_RIGHT.pkl`): the pickle machine, chumpy objects, the model assembly.
pub fn mano_pickle(data: &[u8]) {
    let options = flowhoi_mano::load::LoadOptions::default();
    if let Ok(m) =
        flowhoi_mano::HandModel::from_pkl_bytes(Path::new("x.pkl"), data, Hand::Right, &options)
    {
        // A model that loads can pose its rest hand.
        let _ = m.forward(&flowhoi_mano::HandParams::new(flowhoi_mano::HandPose::Pca(
            vec![0.0; 6],
        )));
    }
}

/// PLY scenes (3DGS splats, point clouds): `--scene x.ply`.
pub fn ply_scene(data: &[u8]) {
    let _ = flowhoi_scene_tokens::ply::parse_ply(data);
}

/// PLY meshes (`--object x.ply`, GRAB's object meshes).
pub fn ply_mesh(data: &[u8]) {
    if let Ok(m) = flowhoi_scene_tokens::ply::parse_ply_mesh(data) {
        let n = m.vertices.len();
        // Faces index only vertices that exist.
        assert!(
            m.faces.iter().flatten().all(|&i| (i as usize) < n),
            "face index past {n} vertices"
        );
    }
}

/// URDF robot descriptions (the Allegro hands' format).
///
/// Under libFuzzer (feature `libfuzzer`), inputs that declare or use XML namespaces are
/// skipped: RustyXML's printer inside urdf-rs panics on some of them, `from_urdf_str` catches
/// that panic and returns an error, but libFuzzer's panic hook aborts on any panic, caught or
/// not, so every such input would stop the run. The replay test (no such hook) still runs
/// them, `fuzz/regressions/urdf/namespace_prefix_panic` included, through the full loader.
pub fn urdf(data: &[u8]) {
    if cfg!(feature = "libfuzzer") && data.windows(4).any(|w| w == b"xmln" || w == b"xml:") {
        return;
    }
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = flowhoi_retarget::tree::KinematicTree::from_urdf_str(text, None);
    }
}

/// Dataset manifests (`manifest.json`): `Dataset::open` on a directory holding it.
pub fn manifest(data: &[u8]) {
    let dir = scratch().join("dataset");
    if let Err(e) = std::fs::create_dir_all(&dir) {
        panic!("scratch directory {}: {e}", dir.display());
    }
    let p = dir.join("manifest.json");
    if let Err(e) = std::fs::write(&p, data) {
        panic!("scratch file {}: {e}", p.display());
    }
    if let Ok(ds) = flowhoi_data::dataset::Dataset::open(&dir) {
        let _ = ds.load(None);
    }
}

/// Splits the input into a shape (the first byte: rank 0–3, then a byte per dimension) and
/// f32 values (the rest, 4 bytes each, as many as the shape holds, cycled).
fn shaped_floats(data: &[u8]) -> Option<(Vec<usize>, Vec<f32>)> {
    let (&rank, rest) = data.split_first()?;
    let rank = usize::from(rank % 4);
    let (dims, values) = rest.split_at_checked(rank)?;
    let shape: Vec<usize> = dims.iter().map(|&d| usize::from(d % 16)).collect();
    let n: usize = shape.iter().product();
    let pool: Vec<f32> = values
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if pool.is_empty() && n > 0 {
        return None;
    }
    let vals = (0..n).map(|i| pool[i % pool.len()]).collect();
    Some((shape, vals))
}

/// `write_npy` then `read_npy` gives back the same shape and bits (NaNs included).
pub fn roundtrip_npy(data: &[u8]) {
    let Some((shape, vals)) = shaped_floats(data) else {
        return;
    };
    let Ok(a) = NpyArray::new(shape.clone(), vals.clone()) else {
        return;
    };
    let p = scratch().join("rt.npy");
    if write_npy(&p, &a).is_err() {
        return;
    }
    let back: NpyArray<f32> = match read_npy(&p) {
        Ok(b) => b,
        Err(e) => panic!("a written .npy does not read back: {e}"),
    };
    assert_eq!(back.shape(), shape.as_slice());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(back.data()), bits(&vals));
}

/// `write_npz` then `read_npz`: the input, split at its `0xFF` bytes, gives up to four arrays
/// (see `shaped_floats`), each named by its part's last byte from a list that includes
/// awkward names (empty, a path, `.npy` already on, non-ASCII, a duplicate). Either a typed
/// error, or every array reads back under its name with the same shape and bits.
pub fn roundtrip_npz(data: &[u8]) {
    use flowhoi_hoi_repr::npy::{read_npz, write_npz};
    const NAMES: [&str; 7] = ["motion", "a/b", "", "x.npy", "\u{fc}ber", "motion", "Mean"];
    let mut arrays = Vec::new();
    for part in data.split(|&b| b == 0xFF).take(4) {
        let Some(&last) = part.last() else {
            continue;
        };
        let Some((shape, vals)) = shaped_floats(part) else {
            continue;
        };
        let Ok(a) = NpyArray::new(shape, vals) else {
            continue;
        };
        arrays.push((NAMES[usize::from(last) % NAMES.len()], a));
    }
    let p = scratch().join("rt.npz");
    let refs: Vec<(&str, &NpyArray<f32>)> = arrays.iter().map(|(n, a)| (*n, a)).collect();
    if write_npz(&p, &refs).is_err() {
        return;
    }
    let back = match read_npz::<f32>(&p) {
        Ok(b) => b,
        Err(e) => panic!("a written .npz does not read back: {e}"),
    };
    assert_eq!(
        back.len(),
        arrays.len(),
        "{:?}",
        back.iter().map(|(n, _)| n).collect::<Vec<_>>()
    );
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (name, a) in &arrays {
        let Some((_, b)) = back.iter().find(|(n, _)| n == name) else {
            panic!("{name:?} is missing after the round trip");
        };
        assert_eq!(b.shape(), a.shape(), "{name:?}");
        assert_eq!(bits(b.data()), bits(a.data()), "{name:?}");
    }
}

/// `write_splats_ply` then `read_ply` gives back the same splats, bit for bit.
pub fn roundtrip_ply(data: &[u8]) {
    use flowhoi_scene_tokens::ply::{GaussianSplats, Scene, read_ply, write_splats_ply};
    let floats: Vec<f32> = data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    // 14 floats a splat: position, opacity, scales, rotation, colour.
    let splats: Vec<&[f32]> = floats.chunks_exact(14).collect();
    let s = GaussianSplats {
        positions: splats.iter().map(|c| [c[0], c[1], c[2]]).collect(),
        opacity_logits: splats.iter().map(|c| c[3]).collect(),
        log_scales: splats.iter().map(|c| [c[4], c[5], c[6]]).collect(),
        rotations: splats.iter().map(|c| [c[7], c[8], c[9], c[10]]).collect(),
        sh_dc: splats.iter().map(|c| [c[11], c[12], c[13]]).collect(),
        sh_rest: Vec::new(),
        sh_rest_per_splat: 0,
    };
    let p = scratch().join("rt.ply");
    if write_splats_ply(&p, &s).is_err() {
        return;
    }
    match read_ply(&p) {
        Ok(Scene::Splats(back)) => {
            let bits = |v: &[[f32; 3]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&back.positions), bits(&s.positions));
            assert_eq!(bits(&back.sh_dc), bits(&s.sh_dc));
            assert_eq!(
                back.opacity_logits
                    .iter()
                    .map(|x| x.to_bits())
                    .collect::<Vec<_>>(),
                s.opacity_logits
                    .iter()
                    .map(|x| x.to_bits())
                    .collect::<Vec<_>>()
            );
        }
        // No splats at all reads back as an empty scene of either kind.
        Ok(Scene::Points(p)) if s.positions.is_empty() => {
            assert!(p.positions.is_empty());
        }
        Ok(Scene::Points(_)) => panic!("written splats read back as a plain point cloud"),
        Err(e) => {
            if !s.positions.is_empty() {
                panic!("written splats do not read back: {e}");
            }
        }
    }
}

/// Scene feature bundles (`.safetensors` of coords, spatial, semantic, mask). One that loads
/// writes and reads back to the same features.
pub fn scene_features(data: &[u8]) {
    use flowhoi_scene_tokens::features::PointFeatures;
    let p = file("features.safetensors", data);
    let Ok(f) = PointFeatures::from_safetensors(&p) else {
        return;
    };
    assert_eq!(f.spatial.len(), f.len() * f.spatial_dim);
    assert_eq!(f.semantic.len(), f.len() * f.semantic_dim);
    assert_eq!(f.mask.len(), f.len());
    let q = scratch().join("features_back.safetensors");
    if let Err(e) = f.write_safetensors(&q) {
        panic!("loaded features do not write: {e}");
    }
    match PointFeatures::from_safetensors(&q) {
        Ok(back) => assert_eq!(back, f),
        Err(e) => panic!("written features do not read back: {e}"),
    }
}

/// A 117-D sequence (1 to 4 frames, the input's f32s cycled; the first byte picks the frame
/// count) and a cube scaled by the input decoded with the embedded MANO hands and written as
/// `.glb`: either a typed error, or a file the `gltf` crate parses whose object mesh and object
/// track are the written ones, bit for bit, with every accessor bound a number.
pub fn roundtrip_glb(data: &[u8]) {
    use flowhoi_export::decode::decode;
    use flowhoi_export::glb::glb_bytes;
    use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
    use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    use flowhoi_mano::embedded::embedded_hand;
    let Some((&head, rest)) = data.split_first() else {
        return;
    };
    let pool: Vec<f32> = rest
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let Some(&scale) = pool.first() else {
        return;
    };
    let frames = 1 + usize::from(head % 4);
    let dim = FrameLayout::GRAB_117.dim();
    let values: Vec<f32> = (0..frames * dim).map(|i| pool[i % pool.len()]).collect();
    let Ok(seq) = HoiSequence::new(&FrameLayout::GRAB_117, values) else {
        return;
    };
    let (v, f) = unit_cube();
    let Ok(mesh) = ObjectMesh::new(v.iter().map(|p| p * scale).collect(), f) else {
        return;
    };
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let Ok(dec) = decode(&seq, l, r) else {
        return;
    };
    let Ok(bytes) = glb_bytes(&dec, [l, r], &mesh, 30.0) else {
        return;
    };
    let g = match gltf::Gltf::from_slice(&bytes) {
        Ok(g) => g,
        Err(e) => panic!("a written .glb does not parse: {e}"),
    };
    for a in g.accessors() {
        for bound in [a.min(), a.max()].into_iter().flatten() {
            let ok = bound
                .as_array()
                .is_some_and(|b| b.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)));
            assert!(
                ok,
                "accessor {} has a bound that is not a number: {bound}",
                a.index()
            );
        }
    }
    let Some(blob) = g.blob.as_deref() else {
        panic!("a written .glb has no binary chunk");
    };
    // Every float the file holds is finite.
    for a in g.accessors() {
        if a.data_type() != gltf::accessor::DataType::F32 {
            continue;
        }
        let Some(view) = a.view() else {
            panic!("accessor {} has no buffer view", a.index());
        };
        let start = view.offset() + a.offset();
        let len = a.count() * a.dimensions().multiplicity() * 4;
        let Some(bytes) = blob.get(start..start + len) else {
            panic!("accessor {} runs past the binary chunk", a.index());
        };
        for (i, c) in bytes.chunks_exact(4).enumerate() {
            let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            assert!(v.is_finite(), "accessor {} value {i} is {v}", a.index());
        }
    }
    let bits = |v: &[[f32; 3]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    let Some(object) = g.meshes().find(|m| m.name() == Some("object")) else {
        panic!("no object mesh in the .glb");
    };
    for prim in object.primitives() {
        let read: Vec<[f32; 3]> = prim
            .reader(|_| Some(blob))
            .read_positions()
            .map(|it| it.collect())
            .unwrap_or_default();
        let written: Vec<[f32; 3]> = mesh.vertices().iter().map(|p| [p.x, p.y, p.z]).collect();
        assert_eq!(bits(&read), bits(&written), "object vertices");
    }
    let Some(anim) = g.animations().next() else {
        panic!("no animation in the .glb");
    };
    let Some(node) = g.nodes().find(|n| n.name() == Some("object")) else {
        panic!("no object node in the .glb");
    };
    for ch in anim
        .channels()
        .filter(|c| c.target().node().index() == node.index())
    {
        if let Some(gltf::animation::util::ReadOutputs::Translations(it)) =
            ch.reader(|_| Some(blob)).read_outputs()
        {
            let read: Vec<[f32; 3]> = it.collect();
            let written: Vec<[f32; 3]> = dec
                .object_translation
                .iter()
                .map(|t| [t.x, t.y, t.z])
                .collect();
            assert_eq!(bits(&read), bits(&written), "object translation");
        }
    }
}
