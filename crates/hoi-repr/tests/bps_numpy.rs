//! The BPS basis and numpy's legacy generator against files numpy wrote.

use flowhoi_hoi_repr::bps::BpsBasis;
use flowhoi_hoi_repr::npy::{NpyArray, read_npy, read_npz_array};
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

use crate::common::local_fixture;

#[test]
fn legacy_random_state_matches_numpy() {
    let path = local_fixture("numpy_rng_seed13.npz");
    let normals: NpyArray<f64> = read_npz_array(&path, "normals").unwrap();
    let uniforms: NpyArray<f64> = read_npz_array(&path, "uniforms").unwrap();
    let mut rng = LegacyRandomState::new(13);
    for &n in normals.data() {
        assert_eq!(rng.standard_normal(), n);
    }
    for &u in uniforms.data() {
        assert_eq!(rng.uniform(0.0, 1.0), u);
    }
}

#[test]
fn flowhoi_basis_equals_the_bps_package_basis() {
    let want: NpyArray<f64> = read_npy(local_fixture("bps_basis_seed13.npy")).unwrap();
    assert_eq!(want.shape(), &[1024, 3]);
    let got = BpsBasis::flowhoi();
    for (i, (p, w)) in got
        .points()
        .iter()
        .zip(want.data().chunks_exact(3))
        .enumerate()
    {
        for k in 0..3 {
            // Bit-exact in f64, so equal after the cast to f32.
            assert_eq!(p[k], w[k] as f32, "point {i} coordinate {k}");
        }
    }
    let loaded = BpsBasis::from_npy(local_fixture("bps_basis_seed13.npy")).unwrap();
    assert_eq!(loaded, got);
}
