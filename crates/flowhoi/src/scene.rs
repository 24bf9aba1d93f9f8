//! Scene inputs of scene-conditioned interaction models (the released HOT3D variant, spec
//! §1.9 and §3): what `--scene` reads. The reading lives in `flowhoi-scene-tokens`
//! ([`SceneInput::load`], whose docs list the forms a scene may take); this module reads a
//! scene for a loaded interaction model's configuration.

use std::path::Path;

use flowhoi_flow::dit::SceneConfig;
pub use flowhoi_scene_tokens::input::{
    DESCRIPTOR_RADIUS, FPS_POINTS, OCCUPANCY_EXTENT, SceneInput, SceneNeeds,
};

use crate::generate::GenerateError;

/// Reads the scene at `path` for a model of `config` ([`SceneInput::load`] with
/// [`SceneConfig::scene_needs`]), with `anchor` (the sequence's transition-frame object
/// position, [`crate::generate::InitialState::anchor`]) subtracted from its coordinates.
///
/// # Errors
/// [`GenerateError::Scene`] naming the path: see [`SceneInput::load`].
pub fn load_scene(
    path: &Path,
    anchor: [f32; 3],
    config: &SceneConfig,
) -> Result<SceneInput, GenerateError> {
    Ok(SceneInput::load(path, anchor, &config.scene_needs())?)
}
