#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]

pub mod checks;
pub mod contact_guidance;
pub mod eval;
pub mod generate;
pub mod hands;
mod job;
pub mod memory;
pub mod mesh;
pub mod outputs;
pub mod preset;
pub mod scene;
pub mod simulate;

#[doc(inline)]
pub use flowhoi_contact as contact;
#[doc(inline)]
pub use flowhoi_data as data;
#[doc(inline)]
pub use flowhoi_export as export;
#[doc(inline)]
pub use flowhoi_flow as flow;
#[doc(inline)]
pub use flowhoi_hoi_repr as hoi_repr;
#[doc(inline)]
pub use flowhoi_mano as mano;
#[doc(inline)]
pub use flowhoi_metrics as metrics;
#[doc(inline)]
pub use flowhoi_retarget as retarget;
#[doc(inline)]
pub use flowhoi_scene_tokens as scene_tokens;
#[doc(inline)]
pub use flowhoi_sim as sim;
#[doc(inline)]
pub use flowhoi_text as text;
#[cfg(feature = "train")]
#[doc(inline)]
pub use flowhoi_train as train;
