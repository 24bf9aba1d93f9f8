//! Occupancy grids for the global scene token (spec §1.9, §3.5): float32 `[Z, Y, X]` arrays,
//! `[24, 48, 48]` for the released HOT3D model, read by the ViT with the `Z` (height) axis as
//! its 24 channels.
//!
//! How the released maps were computed is not in the release (spec §1.9: UNVERIFIED). This
//! module makes every choice explicit instead of guessing: the caller gives an axis-aligned box
//! in the scene's frame (metres, `z` up, the GRAB convention); the box is cut into
//! `X × Y × Z` equal cells, half-open `[min, max)` on each axis; a cell is occupied (1.0) when
//! at least `min_points` points fall in it, else 0.0; points outside the box are ignored. The
//! flat layout is C order over `[Z, Y, X]`: index `(z · Y + y) · X + x`, `x` fastest, and
//! index 0 is the cell at the box's minimum corner.

use std::path::Path;

use crate::error::{Error, Result};

/// The released grid shape, `[Z, Y, X]`.
pub const RELEASED_SHAPE: [usize; 3] = [24, 48, 48];

/// What to voxelise into.
///
/// # Example
/// ```
/// use flowhoi_scene_tokens::occupancy::{OccupancySpec, RELEASED_SHAPE};
/// // 2.4 m × 2.4 m around an anchor on the floor, 1.2 m high: 5 cm cells.
/// let spec = OccupancySpec::centered([0.3, -0.2, 0.0], [2.4, 2.4, 1.2]);
/// assert_eq!(spec.shape, RELEASED_SHAPE);
/// assert_eq!(spec.cell_size(), [0.05, 0.05, 0.05]);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccupancySpec {
    /// The box's minimum corner `(x, y, z)`, metres.
    pub min: [f32; 3],
    /// Its maximum corner.
    pub max: [f32; 3],
    /// `[Z, Y, X]` cells.
    pub shape: [usize; 3],
    /// Points needed to call a cell occupied (at least 1).
    pub min_points: u32,
}

impl OccupancySpec {
    /// The released shape over a box centred on `anchor` in `x` and `y`, with its floor at the
    /// anchor's `z`, of extent `size = (x, y, z)`.
    pub fn centered(anchor: [f32; 3], size: [f32; 3]) -> Self {
        OccupancySpec {
            min: [
                anchor[0] - size[0] / 2.0,
                anchor[1] - size[1] / 2.0,
                anchor[2],
            ],
            max: [
                anchor[0] + size[0] / 2.0,
                anchor[1] + size[1] / 2.0,
                anchor[2] + size[2],
            ],
            shape: RELEASED_SHAPE,
            min_points: 1,
        }
    }

    /// Cell edge lengths `(x, y, z)`.
    pub fn cell_size(&self) -> [f32; 3] {
        let [nz, ny, nx] = self.shape;
        [
            (self.max[0] - self.min[0]) / nx as f32,
            (self.max[1] - self.min[1]) / ny as f32,
            (self.max[2] - self.min[2]) / nz as f32,
        ]
    }
}

/// Voxelises `points` (`(x, y, z)`, metres) into a `[Z, Y, X]` occupancy grid.
///
/// # Errors
/// [`Error::OutOfDomain`] for an empty or inverted box, a zero dimension or `min_points = 0`;
/// [`Error::NonFinite`] for a NaN point.
///
/// # Example
/// ```
/// use flowhoi_scene_tokens::occupancy::{OccupancySpec, occupancy};
/// let spec = OccupancySpec { min: [0.0; 3], max: [1.0, 1.0, 1.0], shape: [2, 2, 2], min_points: 1 };
/// let g = occupancy(&[[0.9, 0.1, 0.6], [2.0, 0.0, 0.0]], &spec)?;
/// // x = 1, y = 0, z = 1 → index (1·2 + 0)·2 + 1 = 5; the second point is outside.
/// assert_eq!(g, vec![0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
/// # Ok::<(), flowhoi_scene_tokens::Error>(())
/// ```
pub fn occupancy(points: &[[f32; 3]], spec: &OccupancySpec) -> Result<Vec<f32>> {
    let [nz, ny, nx] = spec.shape;
    if nx == 0 || ny == 0 || nz == 0 {
        return Err(Error::OutOfDomain {
            what: "occupancy grid dimension",
            value: 0.0,
            domain: "1..",
        });
    }
    for a in 0..3 {
        let extent = spec.max[a] - spec.min[a];
        if extent.is_nan() || extent <= 0.0 || !spec.min[a].is_finite() || !spec.max[a].is_finite()
        {
            return Err(Error::OutOfDomain {
                what: "occupancy box extent (max − min) on an axis",
                value: f64::from(spec.max[a] - spec.min[a]),
                domain: "(0, inf)",
            });
        }
    }
    if spec.min_points == 0 {
        return Err(Error::OutOfDomain {
            what: "min_points",
            value: 0.0,
            domain: "1..",
        });
    }
    let dims = [nx, ny, nz];
    let mut counts = vec![0u32; nx * ny * nz];
    for (i, p) in points.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite {
                what: "points for the occupancy grid",
                index: i,
            });
        }
        let mut c = [0usize; 3];
        let mut inside = true;
        for a in 0..3 {
            let t = (p[a] - spec.min[a]) / (spec.max[a] - spec.min[a]) * dims[a] as f32;
            if t.is_nan() || t < 0.0 || t >= dims[a] as f32 || p[a] >= spec.max[a] {
                inside = false;
                break;
            }
            c[a] = (t as usize).min(dims[a] - 1);
        }
        if inside {
            counts[(c[2] * ny + c[1]) * nx + c[0]] += 1;
        }
    }
    Ok(counts
        .into_iter()
        .map(|n| if n >= spec.min_points { 1.0 } else { 0.0 })
        .collect())
}

/// Writes a grid as a float32 `.npy` of shape `[Z, Y, X]`, the released occupancy file format
/// (`<occ_maps_path>/<data_id>.npy`), atomically.
///
/// # Errors
/// [`Error::ShapeMismatch`] if `grid` does not hold `Z·Y·X` values; [`Error::Io`] on failure.
pub fn write_occupancy_npy(path: impl AsRef<Path>, grid: &[f32], shape: [usize; 3]) -> Result<()> {
    use flowhoi_hoi_repr::npy::{NpyArray, write_npy};
    let path = path.as_ref();
    let a = NpyArray::new(shape.to_vec(), grid.to_vec()).map_err(|_| Error::ShapeMismatch {
        what: "occupancy grid",
        expected: "Z·Y·X values",
        got: grid.len(),
    })?;
    write_npy(path, &a).map_err(|e| Error::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    })
}

/// Reads a released-format occupancy `.npy` (`[Z, Y, X]`, float32 or float64).
///
/// # Errors
/// [`Error::Io`] for an unreadable file; [`Error::ShapeMismatch`] for a rank other than 3.
pub fn read_occupancy_npy(path: impl AsRef<Path>) -> Result<(Vec<f32>, [usize; 3])> {
    let path = path.as_ref();
    let a: flowhoi_hoi_repr::npy::NpyArray<f32> =
        flowhoi_hoi_repr::npy::read_npy(path).map_err(|e| Error::Io {
            path: path.display().to_string(),
            source: std::io::Error::other(e),
        })?;
    let s = a.shape().to_vec();
    if s.len() != 3 {
        return Err(Error::ShapeMismatch {
            what: "occupancy array rank",
            expected: "3 ([Z, Y, X])",
            got: s.len(),
        });
    }
    Ok((a.into_data(), [s[0], s[1], s[2]]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_and_bounds_are_half_open() {
        let spec = OccupancySpec {
            min: [-1.0, -1.0, 0.0],
            max: [1.0, 1.0, 1.0],
            shape: [4, 8, 8],
            min_points: 1,
        };
        let g = occupancy(
            &[[-1.0, -1.0, 0.0], [1.0, 0.0, 0.5], [0.999, 0.999, 0.999]],
            &spec,
        )
        .unwrap();
        assert_eq!(g.len(), 256);
        assert_eq!(g[0], 1.0, "the minimum corner is in cell 0");
        assert_eq!(g[255], 1.0, "just below the maximum is the last cell");
        assert_eq!(g.iter().sum::<f32>(), 2.0, "x = max is outside");
    }

    #[test]
    fn min_points_thresholds_and_round_trip() {
        let spec = OccupancySpec {
            min: [0.0; 3],
            max: [1.0; 3],
            shape: [1, 1, 2],
            min_points: 2,
        };
        let g = occupancy(&[[0.1, 0.5, 0.5], [0.2, 0.5, 0.5], [0.7, 0.5, 0.5]], &spec).unwrap();
        assert_eq!(g, vec![1.0, 0.0]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("occ.npy");
        write_occupancy_npy(&p, &g, [1, 1, 2]).unwrap();
        assert_eq!(read_occupancy_npy(&p).unwrap(), (g, [1, 1, 2]));
        let bad = OccupancySpec {
            max: [0.0; 3],
            ..spec
        };
        assert!(occupancy(&[], &bad).is_err());
        assert!(occupancy(&[[f32::NAN; 3]], &spec).is_err());
    }
}
