//! Integration tests of flowhoi-hoi-repr against reference fixtures: the official FlowHOI
//! primitives (`tests/fixtures/flowhoi-official/F_primitives`), numpy and trimesh outputs
//! (`crates/hoi-repr/tests/fixtures`, made by `scripts/make_hoi_repr_fixtures.py`).
#![allow(clippy::unwrap_used, clippy::panic, missing_docs, unreachable_pub)]

mod bps_numpy;
mod common;
mod primitives;
mod sdf_trimesh;
