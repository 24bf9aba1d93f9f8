//! Path math against the released code's primitive outputs.
use std::path::PathBuf;

use flowhoi_flow::path::{time_grid, velocity_from_x1, x_t_from_x1};
use safetensors::SafeTensors;

fn tensor(st: &SafeTensors<'_>, key: &str) -> Vec<f32> {
    let t = st.tensor(key).unwrap();
    t.data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn fixture() -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/flowhoi-official/F_primitives/primitives.safetensors");
    std::fs::read(p).unwrap()
}

#[test]
fn path_and_velocity_match_reference_bit_for_bit() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (x1, x_t, noise, t) = (
        tensor(&st, "flow/in/x1"),
        tensor(&st, "flow/in/x_t"),
        tensor(&st, "flow/in/noise"),
        tensor(&st, "flow/in/t"),
    );
    let per = x1.len() / t.len();
    for (sigma, name) in [(1e-4, "0.0001"), (0.0, "0.0")] {
        let want_v = tensor(&st, &format!("flow/sigma{name}/out/velocity"));
        let want_x = tensor(&st, &format!("flow/sigma{name}/out/x_t"));
        for (b, &tb) in t.iter().enumerate() {
            let r = b * per..(b + 1) * per;
            let v = velocity_from_x1(&x1[r.clone()], &x_t[r.clone()], tb, sigma).unwrap();
            assert_eq!(
                v,
                want_v[r.clone()],
                "velocity sigma {sigma} sample {b} (t = {tb})"
            );
            let x = x_t_from_x1(&x1[r.clone()], &noise[r.clone()], tb, sigma).unwrap();
            assert_eq!(x, want_x[r], "x_t sigma {sigma} sample {b}");
        }
    }
}

#[test]
fn time_grid_is_the_sampler_grid() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(
        time_grid(50).unwrap(),
        tensor(&st, "timestep_embedding/in/t_sampler50")
    );
    assert_eq!(
        time_grid(5).unwrap(),
        tensor(&st, "timestep_embedding/in/t_sampler5")
    );
}
