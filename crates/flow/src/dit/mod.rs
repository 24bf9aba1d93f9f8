//! The HOIDiT of the released code (spec §2), in burn.

mod args;
mod config;
mod execution;
mod host;
mod layers;
mod model;
mod modulation;
mod scene;

pub use args::ReleasedConfig;
pub use config::{BPS_ENCODER_HIDDEN, DitConfig, PoseCondType};
pub use execution::Execution;
pub use host::{HostDit, HostScene, HostSceneDit, HostText};
pub use layers::{KeyValue, LayerNorm, Linear, MultiheadAttention};
pub use model::{
    DitBlock, DitInput, EncodedText, HoiDit, Prediction, positional_table, timestep_embedding,
};
pub use scene::{
    EncodedScene, FusionConfig, GatedSceneFusion, OccupancyVit, PerceiverLayer, SceneConfig,
    SceneEncoder, SceneHoiDit, SceneInputs, VitConfig, VitLayer,
};
