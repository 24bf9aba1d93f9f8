//! Feature normalisation: z-score with dataset Mean/Std and the optional random projection with
//! its *stored* inverse (spec §1.5).
//!
//! With `σ' = σ · s0 + s1` (`std_scale_shift = (s0, s1)`, default `(1, 0)`):
//! - transform `Tf(p) = ((p − μ) / σ') · P` (row vectors; `· P` only when projecting);
//! - inverse `Inv(z) = (z · P⁻¹) · σ' + μ`.
//!
//! `P⁻¹` is always the one shipped beside `P`, never computed here: the released inverse is only
//! an approximate inverse (DiffH2O's satisfies `P·P⁻¹ ≈ I` to 1e-4), and the released outputs
//! were made with it.
//!
//! Arithmetic follows the released torch path: statistics (often float64 files) are prepared in
//! `f64` and cast to `f32`, then every element-wise step is `f32`.

use std::ops::Range;
use std::path::Path;

use crate::error::{Error, Result, check_finite};
use crate::layout::FrameLayout;
use crate::math::Real;
use crate::npy::{NpyArray, read_npy};
use crate::sequence::HoiSequence;

/// Whether a call applies the dataset's projection (spec §1.5 lists which released calls turn
/// it off: every grasp-stage transform and the guidance gradients).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::normalize::ProjectionUse;
/// assert_eq!(ProjectionUse::default(), ProjectionUse::Default);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ProjectionUse {
    /// Project if the normaliser has a projection.
    #[default]
    Default,
    /// Never project.
    Off,
}

/// A square projection `P` and its stored inverse, applied to row vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct Projection {
    dim: usize,
    p: Vec<Real>,
    p_inv: Vec<Real>,
}

fn row_times_matrix(row: &[Real], m: &[Real], dim: usize, out: &mut [Real]) {
    // out_j = Σ_i row_i · m_ij as torch's f32 matmul computes it on CPU: an f32 accumulator
    // updated by a fused multiply-add for i = 0, 1, … in order. This reproduces the released
    // outputs bit for bit (the projection fixtures match with zero error), which matters
    // because the stored inverse has large, cancelling entries: an exactly rounded product
    // differs from the reference by 6e-5 at values near 160. The fused step is evaluated in
    // f64 (the f32 × f32 product is exact there) and rounded once to f32.
    let mut acc = vec![0.0 as Real; dim];
    for (i, &r) in row.iter().enumerate() {
        let r = f64::from(r);
        for (a, &v) in acc.iter_mut().zip(&m[i * dim..(i + 1) * dim]) {
            *a = (f64::from(*a) + r * f64::from(v)) as Real;
        }
    }
    out.copy_from_slice(&acc);
}

impl Projection {
    /// Wraps a `dim × dim` row-major `P` and its stored inverse.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if either is not `dim²` long; [`Error::NonFinite`] for NaN.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::Projection;
    /// let p = Projection::new(2, vec![0.0, 1.0, 1.0, 0.0], vec![0.0, 1.0, 1.0, 0.0])?;
    /// let mut row = [1.0, 2.0];
    /// p.project_rows(&mut row)?;
    /// assert_eq!(row, [2.0, 1.0]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn new(dim: usize, p: Vec<Real>, p_inv: Vec<Real>) -> Result<Self> {
        for (name, m) in [("projection P", &p), ("inverse projection", &p_inv)] {
            if m.len() != dim * dim {
                return Err(Error::shape(name, format!("{dim} x {dim}"), m.len()));
            }
            check_finite(name, m)?;
        }
        Ok(Projection { dim, p, p_inv })
    }

    /// Loads `P` and its stored inverse from two square `.npy` files.
    ///
    /// # Errors
    /// [`Error::Io`] if either file is missing (a missing inverse is an error, never recomputed),
    /// [`Error::Npy`] for a bad file, [`Error::ShapeMismatch`] if not square or not the same size.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{normalize::Projection, npy::{NpyArray, write_npy}};
    /// let dir = tempfile::tempdir()?;
    /// let eye = NpyArray::new(vec![2, 2], vec![1.0f32, 0.0, 0.0, 1.0])?;
    /// write_npy(dir.path().join("P.npy"), &eye)?;
    /// write_npy(dir.path().join("inv_P.npy"), &eye)?;
    /// let p = Projection::from_npy(dir.path().join("P.npy"), dir.path().join("inv_P.npy"))?;
    /// assert_eq!(p.dim(), 2);
    /// assert_eq!(Projection::from_dataset_dir(dir.path(), "P.npy")?, p);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_npy(p_path: impl AsRef<Path>, inv_path: impl AsRef<Path>) -> Result<Self> {
        let load = |path: &Path| -> Result<(usize, Vec<Real>)> {
            let a: NpyArray<Real> = read_npy(path)?;
            match a.shape() {
                [r, c] if r == c => Ok((*r, a.into_data())),
                s => Err(Error::shape(
                    path.display().to_string(),
                    "[F, F]",
                    format!("{s:?}"),
                )),
            }
        };
        let (d1, p) = load(p_path.as_ref())?;
        let (d2, p_inv) = load(inv_path.as_ref())?;
        if d1 != d2 {
            return Err(Error::shape(
                inv_path.as_ref().display().to_string(),
                d1,
                d2,
            ));
        }
        Projection::new(d1, p, p_inv)
    }

    /// Loads `<dir>/<name>` and `<dir>/inv_<name>`, the released file naming (spec §1.5).
    ///
    /// # Errors
    /// As [`Projection::from_npy`].
    pub fn from_dataset_dir(dir: impl AsRef<Path>, name: &str) -> Result<Self> {
        let dir = dir.as_ref();
        Projection::from_npy(dir.join(name), dir.join(format!("inv_{name}")))
    }

    /// Width `F`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The sub-matrices `P[idx][:, idx]` and `P⁻¹[idx][:, idx]` (the traj-only rule).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if the range runs past `dim`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::Projection;
    /// let p = Projection::new(3, (0..9).map(|v| v as f32).collect(), vec![0.0; 9])?;
    /// let sub = p.subset(1..3)?;
    /// let mut row = [1.0, 0.0];
    /// sub.project_rows(&mut row)?;
    /// assert_eq!(row, [4.0, 5.0]); // row 1 of P, columns 1..3
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn subset(&self, idx: Range<usize>) -> Result<Projection> {
        if idx.end > self.dim || idx.is_empty() {
            return Err(Error::shape(
                "projection subset",
                format!("a range within 0..{}", self.dim),
                format!("{idx:?}"),
            ));
        }
        let sub = |m: &[Real]| -> Vec<Real> {
            idx.clone()
                .flat_map(|r| {
                    m[r * self.dim + idx.start..r * self.dim + idx.end]
                        .iter()
                        .copied()
                })
                .collect()
        };
        Ok(Projection {
            dim: idx.len(),
            p: sub(&self.p),
            p_inv: sub(&self.p_inv),
        })
    }

    fn apply(&self, m: &[Real], rows: &mut [Real]) -> Result<()> {
        if !rows.len().is_multiple_of(self.dim) {
            return Err(Error::shape(
                "projected rows",
                format!("a multiple of {}", self.dim),
                rows.len(),
            ));
        }
        let mut out = vec![0.0; self.dim];
        for row in rows.chunks_exact_mut(self.dim) {
            row_times_matrix(row, m, self.dim, &mut out);
            row.copy_from_slice(&out);
        }
        Ok(())
    }

    /// `z ← z · P` for each row of `rows`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `rows` is not a whole number of rows.
    pub fn project_rows(&self, rows: &mut [Real]) -> Result<()> {
        self.apply(&self.p, rows)
    }

    /// `z ← z · P⁻¹` (the stored inverse) for each row of `rows`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `rows` is not a whole number of rows.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::Projection;
    /// let p = Projection::new(1, vec![2.0], vec![0.5])?;
    /// let mut z = [3.0];
    /// p.project_rows(&mut z)?;
    /// p.unproject_rows(&mut z)?;
    /// assert_eq!(z, [3.0]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn unproject_rows(&self, rows: &mut [Real]) -> Result<()> {
        self.apply(&self.p_inv, rows)
    }
}

/// z-score normalisation with an optional projection.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
/// let n = Normalizer::new(&[1.0, 2.0], &[2.0, 4.0], (1.0, 0.0))?;
/// let z = n.transform(&[3.0, 6.0], ProjectionUse::Default)?;
/// assert_eq!(z, vec![1.0, 1.0]);
/// assert_eq!(n.inverse(&z, ProjectionUse::Default)?, vec![3.0, 6.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    mean: Vec<Real>,
    std: Vec<Real>,
    projection: Option<Projection>,
}

impl Normalizer {
    /// From per-feature `mean` and `std` and `std_scale_shift = (s0, s1)`: `σ' = σ·s0 + s1`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if the lengths differ or are zero; [`Error::NonFinite`] for NaN;
    /// [`Error::InvalidStatistic`] if some `σ' ≤ 0`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// // std_scale_shift (2, 1): σ' = 2·σ + 1.
    /// let n = Normalizer::new(&[0.0], &[1.0], (2.0, 1.0))?;
    /// assert_eq!(n.transform(&[3.0], ProjectionUse::Off)?, vec![1.0]);
    /// assert!(Normalizer::new(&[0.0], &[0.0], (1.0, 0.0)).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn new(mean: &[f64], std: &[f64], scale_shift: (f64, f64)) -> Result<Self> {
        if mean.is_empty() || mean.len() != std.len() {
            return Err(Error::shape("Std", mean.len(), std.len()));
        }
        check_finite("Mean", mean)?;
        check_finite("Std", std)?;
        let scaled: Vec<f64> = std
            .iter()
            .map(|s| s * scale_shift.0 + scale_shift.1)
            .collect();
        if let Some((i, &s)) = scaled
            .iter()
            .enumerate()
            .find(|&(_, &s)| s.is_nan() || s <= 0.0 || (s as Real) == 0.0)
        {
            return Err(Error::InvalidStatistic {
                what: "Std (after scale/shift)".into(),
                index: i,
                value: s,
                why: "must be positive",
            });
        }
        Ok(Normalizer {
            mean: mean.iter().map(|&m| m as Real).collect(),
            std: scaled.iter().map(|&s| s as Real).collect(),
            projection: None,
        })
    }

    /// Reads Mean and Std vectors from `.npy` files (float32 or float64).
    ///
    /// # Errors
    /// [`Error::Io`] / [`Error::Npy`] for bad files, [`Error::ShapeMismatch`] if a file is not a
    /// vector (the message names it), and as [`Normalizer::new`].
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{normalize::Normalizer, npy::{NpyArray, write_npy}};
    /// let dir = tempfile::tempdir()?;
    /// write_npy(dir.path().join("Mean.npy"), &NpyArray::new(vec![2], vec![0.0f64, 1.0])?)?;
    /// write_npy(dir.path().join("Std.npy"), &NpyArray::new(vec![2], vec![1.0f64, 2.0])?)?;
    /// let n = Normalizer::from_npy(dir.path().join("Mean.npy"), dir.path().join("Std.npy"), (1.0, 0.0))?;
    /// assert_eq!(n.dim(), 2);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_npy(
        mean_path: impl AsRef<Path>,
        std_path: impl AsRef<Path>,
        scale_shift: (f64, f64),
    ) -> Result<Self> {
        let load = |path: &Path| -> Result<Vec<f64>> {
            let a: NpyArray<f64> = read_npy(path)?;
            match a.shape() {
                [_] => Ok(a.into_data()),
                [1, _] => Ok(a.into_data()),
                s => Err(Error::shape(
                    path.display().to_string(),
                    "[F]",
                    format!("{s:?}"),
                )),
            }
        };
        Normalizer::new(
            &load(mean_path.as_ref())?,
            &load(std_path.as_ref())?,
            scale_shift,
        )
    }

    /// Adds the dataset's projection.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if its width differs from the statistics'.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, Projection, ProjectionUse};
    /// let swap = Projection::new(2, vec![0.0, 1.0, 1.0, 0.0], vec![0.0, 1.0, 1.0, 0.0])?;
    /// let n = Normalizer::new(&[0.0, 0.0], &[1.0, 1.0], (1.0, 0.0))?.with_projection(swap)?;
    /// assert_eq!(n.transform(&[1.0, 2.0], ProjectionUse::Default)?, vec![2.0, 1.0]);
    /// assert_eq!(n.transform(&[1.0, 2.0], ProjectionUse::Off)?, vec![1.0, 2.0]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn with_projection(mut self, projection: Projection) -> Result<Self> {
        if projection.dim() != self.dim() {
            return Err(Error::shape("projection", self.dim(), projection.dim()));
        }
        self.projection = Some(projection);
        Ok(self)
    }

    /// The features `idx` only (the grasp model uses `0..108`): statistics are indexed and the
    /// projection reduced to `P[idx][:, idx]`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if the range runs past the width.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::Normalizer;
    /// let n = Normalizer::new(&[0.0; 117], &[1.0; 117], (1.0, 0.0))?;
    /// assert_eq!(n.subset(0..108)?.dim(), 108); // the grasp model's features
    /// assert!(n.subset(0..118).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn subset(&self, idx: Range<usize>) -> Result<Self> {
        if idx.end > self.dim() || idx.is_empty() {
            return Err(Error::shape(
                "normaliser subset",
                format!("a range within 0..{}", self.dim()),
                format!("{idx:?}"),
            ));
        }
        Ok(Normalizer {
            mean: self.mean[idx.clone()].to_vec(),
            std: self.std[idx.clone()].to_vec(),
            projection: self
                .projection
                .as_ref()
                .map(|p| p.subset(idx))
                .transpose()?,
        })
    }

    /// Feature width `F`.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The mean `μ` (cast to `f32`).
    ///
    /// # Example
    /// ```
    /// let n = flowhoi_hoi_repr::normalize::Normalizer::new(&[1.0], &[2.0], (1.5, 0.5))?;
    /// assert_eq!((n.mean(), n.std()), (&[1.0][..], &[3.5][..]));
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn mean(&self) -> &[Real] {
        &self.mean
    }

    /// The scaled standard deviation `σ' = σ·s0 + s1` (cast to `f32`).
    pub fn std(&self) -> &[Real] {
        &self.std
    }

    /// The projection, if any.
    pub fn projection(&self) -> Option<&Projection> {
        self.projection.as_ref()
    }

    fn check_rows(&self, rows: &[Real]) -> Result<()> {
        if !rows.len().is_multiple_of(self.dim()) {
            return Err(Error::shape(
                "normaliser input",
                format!("a multiple of {}", self.dim()),
                rows.len(),
            ));
        }
        Ok(())
    }

    /// `Tf(p)` for each row of `rows` (row-major, `F` floats a row).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `rows` is not a whole number of rows.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// let n = Normalizer::new(&[1.0, 1.0], &[0.5, 2.0], (1.0, 0.0))?;
    /// // Two rows of two features.
    /// assert_eq!(n.transform(&[2.0, 3.0, 1.0, 1.0], ProjectionUse::Default)?, vec![2.0, 1.0, 0.0, 0.0]);
    /// assert!(n.transform(&[1.0; 3], ProjectionUse::Default).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn transform(&self, rows: &[Real], projection: ProjectionUse) -> Result<Vec<Real>> {
        self.check_rows(rows)?;
        let mut out: Vec<Real> = rows
            .chunks_exact(self.dim())
            .flat_map(|r| {
                r.iter()
                    .zip(&self.mean)
                    .zip(&self.std)
                    .map(|((x, m), s)| (x - m) / s)
            })
            .collect();
        if let (Some(p), ProjectionUse::Default) = (&self.projection, projection) {
            p.project_rows(&mut out)?;
        }
        Ok(out)
    }

    /// `Inv(z)` for each row of `rows`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `rows` is not a whole number of rows.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// let n = Normalizer::new(&[1.0], &[0.5], (1.0, 0.0))?;
    /// assert_eq!(n.inverse(&[2.0, -2.0], ProjectionUse::Default)?, vec![2.0, 0.0]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn inverse(&self, rows: &[Real], projection: ProjectionUse) -> Result<Vec<Real>> {
        self.check_rows(rows)?;
        let mut z = rows.to_vec();
        if let (Some(p), ProjectionUse::Default) = (&self.projection, projection) {
            p.unproject_rows(&mut z)?;
        }
        for row in z.chunks_exact_mut(self.dim()) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = *x * s + m;
            }
        }
        Ok(z)
    }

    /// The vector–Jacobian product of [`Normalizer::inverse`]: for rows `g = ∂E/∂x` of a
    /// function of the un-normalised frames, the rows `∂E/∂z = (g ⊙ σ') · (P⁻¹)ᵀ` (the stored
    /// inverse's transpose, `ProjectionUse::Default` with a projection), in `f64`. What a
    /// guidance term on the un-normalised sample needs in the model's space.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `rows` is not a whole number of rows.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// let n = Normalizer::new(&[1.0, 0.0], &[0.5, 2.0], (1.0, 0.0))?;
    /// assert_eq!(n.inverse_vjp(&[1.0, 1.0], ProjectionUse::Default)?, vec![0.5, 2.0]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn inverse_vjp(&self, rows: &[f64], projection: ProjectionUse) -> Result<Vec<f64>> {
        let d = self.dim();
        if rows.is_empty() || !rows.len().is_multiple_of(d) {
            return Err(Error::shape(
                "gradient rows",
                format!("a non-zero multiple of {d}"),
                rows.len(),
            ));
        }
        let mut out: Vec<f64> = rows
            .chunks_exact(d)
            .flat_map(|row| row.iter().zip(&self.std).map(|(g, s)| g * f64::from(*s)))
            .collect();
        if let (Some(p), ProjectionUse::Default) = (&self.projection, projection) {
            let mut tmp = vec![0.0f64; d];
            for row in out.chunks_exact_mut(d) {
                // (row · (P⁻¹)ᵀ)_i = Σ_j row_j P⁻¹_ij.
                for (i, t) in tmp.iter_mut().enumerate() {
                    *t = p.p_inv[i * d..(i + 1) * d]
                        .iter()
                        .zip(row.iter())
                        .map(|(m, r)| f64::from(*m) * r)
                        .sum();
                }
                row.copy_from_slice(&tmp);
            }
        }
        Ok(out)
    }

    /// `Inv(Tf(p))` for each row of `rows`, computed as the released loader and sampler do:
    /// `Tf` in float64 (NumPy normalises the dataset's frames with its float64 statistics,
    /// and projects them there), cast to float32, `Inv` in float32 (torch). This is what the
    /// released two-stage sampler's ground-truth keyframes are (spec §5.2). The statistics
    /// are the float32 values this normaliser holds, widened.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `rows` is not a whole number of rows.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// let n = Normalizer::new(&[0.1], &[0.3], (1.0, 0.0))?;
    /// let back = n.round_trip(&[0.7])?;
    /// let z = ((0.7f32 as f64 - 0.1f32 as f64) / 0.3f32 as f64) as f32;
    /// assert_eq!(back, vec![z * 0.3 + 0.1]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn round_trip(&self, rows: &[Real]) -> Result<Vec<Real>> {
        self.check_rows(rows)?;
        let f = self.dim();
        let mut z64 = vec![0.0f64; f];
        let mut z: Vec<Real> = Vec::with_capacity(rows.len());
        for row in rows.chunks_exact(f) {
            for ((o, x), (m, s)) in z64.iter_mut().zip(row).zip(self.mean.iter().zip(&self.std)) {
                *o = (f64::from(*x) - f64::from(*m)) / f64::from(*s);
            }
            match &self.projection {
                Some(p) => z.extend((0..f).map(|j| {
                    let col: f64 = (0..f).map(|k| z64[k] * f64::from(p.p[k * f + j])).sum();
                    col as Real
                })),
                None => z.extend(z64.iter().map(|&v| v as Real)),
            }
        }
        self.inverse(&z, ProjectionUse::Default)
    }

    /// Normalises a physical sequence into model space (`T × F`, frame-major).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if the sequence's width is not the normaliser's.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 4)?;
    /// let n = Normalizer::new(&[0.0; 117], &[1.0; 117], (1.0, 0.0))?;
    /// let z = n.transform_sequence(&seq, ProjectionUse::Default)?;
    /// let back = n.inverse_to_sequence(&z, &FrameLayout::GRAB_117, ProjectionUse::Default)?;
    /// assert_eq!(back, seq);
    /// assert!(n.transform_sequence(&seq.to_grasp(), ProjectionUse::Default).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn transform_sequence(
        &self,
        seq: &HoiSequence,
        projection: ProjectionUse,
    ) -> Result<Vec<Real>> {
        if seq.dim() != self.dim() {
            return Err(Error::shape(
                format!("sequence ({})", seq.layout().name()),
                self.dim(),
                seq.dim(),
            ));
        }
        self.transform(seq.as_slice(), projection)
    }

    /// Maps model-space rows back to a physical sequence in `layout`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `layout` is not the normaliser's width;
    /// [`Error::NonFinite`] if the model produced NaN.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
    /// use flowhoi_hoi_repr::FrameLayout;
    /// let n = Normalizer::new(&[0.0; 108], &[1.0; 108], (1.0, 0.0))?;
    /// let seq = n.inverse_to_sequence(&[0.5; 216], &FrameLayout::GRASP_108, ProjectionUse::Off)?;
    /// assert_eq!(seq.frames(), 2);
    /// assert!(n.inverse_to_sequence(&[f32::NAN; 108], &FrameLayout::GRASP_108, ProjectionUse::Off).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn inverse_to_sequence(
        &self,
        rows: &[Real],
        layout: &'static FrameLayout,
        projection: ProjectionUse,
    ) -> Result<HoiSequence> {
        if layout.dim() != self.dim() {
            return Err(Error::shape(
                format!("layout {}", layout.name()),
                self.dim(),
                layout.dim(),
            ));
        }
        HoiSequence::new(layout, self.inverse(rows, projection)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_statistics_are_rejected() {
        assert!(matches!(
            Normalizer::new(&[0.0, 0.0], &[1.0, 0.0], (1.0, 0.0)),
            Err(Error::InvalidStatistic { index: 1, .. })
        ));
        assert!(Normalizer::new(&[0.0, 0.0], &[1.0, 0.0], (1.0, 0.1)).is_ok());
        assert!(Normalizer::new(&[0.0], &[1.0, 1.0], (1.0, 0.0)).is_err());
        assert!(Normalizer::new(&[f64::NAN], &[1.0], (1.0, 0.0)).is_err());
        let n = Normalizer::new(&[0.0; 3], &[1.0; 3], (1.0, 0.0)).unwrap();
        assert!(n.transform(&[0.0; 4], ProjectionUse::Default).is_err());
        let p = Projection::new(2, vec![1.0; 4], vec![1.0; 4]).unwrap();
        assert!(n.with_projection(p).is_err());
    }

    #[test]
    fn round_trip_with_exact_inverse() {
        let n = Normalizer::new(&[0.5, -1.0, 2.0], &[2.0, 0.5, 4.0], (1.2, 0.05)).unwrap();
        // An exactly invertible permutation-with-scale projection.
        let p = vec![0.0, 2.0, 0.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0];
        let p_inv = vec![0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 2.0, 0.0];
        let n = n
            .with_projection(Projection::new(3, p, p_inv).unwrap())
            .unwrap();
        let x = [0.3, 0.7, -2.0, 1.0, 1.0, 1.0];
        for mode in [ProjectionUse::Default, ProjectionUse::Off] {
            let back = n.inverse(&n.transform(&x, mode).unwrap(), mode).unwrap();
            for (a, b) in back.iter().zip(&x) {
                assert!((a - b).abs() < 1e-6);
            }
        }
        let sub = n.subset(1..3).unwrap();
        assert_eq!(sub.dim(), 2);
        assert_eq!(sub.projection().unwrap().p, vec![0.0, 0.5, 0.0, 0.0]);
    }

    #[test]
    fn missing_inverse_file_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = NpyArray::new(vec![2, 2], vec![1.0f32, 0.0, 0.0, 1.0]).unwrap();
        crate::npy::write_npy(dir.path().join("rand_proj.npy"), &p).unwrap();
        let e = Projection::from_dataset_dir(dir.path(), "rand_proj.npy").unwrap_err();
        assert!(e.to_string().contains("inv_rand_proj.npy"), "{e}");
        crate::npy::write_npy(dir.path().join("inv_rand_proj.npy"), &p).unwrap();
        assert!(Projection::from_dataset_dir(dir.path(), "rand_proj.npy").is_ok());
    }

    #[test]
    fn inverse_vjp_is_the_transpose_of_the_inverse() {
        let d = 3;
        let p: Vec<f32> = (0..9).map(|k| ((k * 7 % 5) as f32) * 0.3 - 0.4).collect();
        let p_inv: Vec<f32> = (0..9).map(|k| ((k * 3 % 7) as f32) * 0.2 - 0.5).collect();
        let n = Normalizer::new(&[0.1, -0.2, 0.3], &[0.5, 2.0, 1.5], (1.0, 0.0))
            .unwrap()
            .with_projection(Projection::new(d, p, p_inv).unwrap())
            .unwrap();
        let z = [0.3f32, -1.2, 0.7, 1.0, 0.0, -0.5];
        let dz = [0.25f32, 0.5, -0.75, 1.0, 0.125, -0.5];
        let g = [0.7f64, -0.3, 1.1, 0.2, 0.9, -0.4];
        let x0 = n.inverse(&z, ProjectionUse::Default).unwrap();
        let zp: Vec<f32> = z.iter().zip(&dz).map(|(a, b)| a + b).collect();
        let x1 = n.inverse(&zp, ProjectionUse::Default).unwrap();
        let lhs: f64 = g
            .iter()
            .zip(x1.iter().zip(&x0))
            .map(|(g, (a, b))| g * f64::from(a - b))
            .sum();
        let v = n.inverse_vjp(&g, ProjectionUse::Default).unwrap();
        let rhs: f64 = v.iter().zip(&dz).map(|(a, b)| a * f64::from(*b)).sum();
        assert!((lhs - rhs).abs() < 1e-5, "{lhs} vs {rhs}");
        assert!(n.inverse_vjp(&g[..4], ProjectionUse::Default).is_err());
    }
}
