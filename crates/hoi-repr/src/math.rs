//! The scalar type used across flowhoi.

/// The one floating-point type of flowhoi's geometry and frames (parry's convention).
///
/// The released FlowHOI models run in float32, so every frame, rotation and distance is `f32`.
/// Statistics read from float64 files are kept in `f64` until they are applied, as the released
/// code does.
pub type Real = f32;
