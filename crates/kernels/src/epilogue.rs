//! Work fused into the tasks of a packed product: [`Finish`] on the output a task has just
//! computed (an activation, the gated residual), [`Prepare`] on the input rows a task packs
//! (the layer norm and adaLN modulation before a product).

use crate::buffers::SharedOut;
use crate::isa::Isa;
use crate::math::map;
use crate::norm::{add_gated, norm_modulate};

/// Work done on a part of a product's output by the task that computed it
/// ([`PackedMatrix::matmul_finish`](crate::PackedMatrix::matmul_finish)).
pub trait Finish: Sync {
    /// False for the no-op (the tasks then skip the call).
    const ACTS: bool = true;

    /// True if this applies to an `[m, n]` output.
    fn fits(&self, m: usize, n: usize) -> bool;

    /// `seg` is row `row` of the output from column `col0` on.
    fn finish(&self, isa: Isa, row: usize, col0: usize, seg: &mut [f32]);
}

impl Finish for () {
    const ACTS: bool = false;

    fn fits(&self, _: usize, _: usize) -> bool {
        true
    }

    fn finish(&self, _: Isa, _: usize, _: usize, _: &mut [f32]) {}
}

/// An activation applied to every output value, as [`map_in_place`](crate::map_in_place) would.
#[derive(Debug, Clone, Copy)]
pub struct Activation<F>(pub F);

impl<F: Fn(f32) -> f32 + Sync> Finish for Activation<F> {
    fn fits(&self, _: usize, _: usize) -> bool {
        true
    }

    fn finish(&self, isa: Isa, _: usize, _: usize, seg: &mut [f32]) {
        on_isa!(Some(isa), map(seg, &self.0))
    }
}

/// The gated residual of adaLN-Zero fed by the product, `h += gate_b ⊙ y`, as
/// [`add_gated_rows`](crate::add_gated_rows) computes it, with `y` the product's output (which is kept).
#[derive(Debug)]
pub struct GatedResidual<'a> {
    h: SharedOut,
    len: usize,
    gate: &'a [f32],
    /// Output rows per sample (per row of `gate`).
    rows: usize,
    d: usize,
    _h: std::marker::PhantomData<&'a mut [f32]>,
}

impl<'a> GatedResidual<'a> {
    /// `h` is `[batch·rows, d]`, `gate` `[batch, d]`; `None` if those do not fit together.
    pub fn new(h: &'a mut [f32], gate: &'a [f32], d: usize) -> Option<Self> {
        if d == 0 || gate.is_empty() || !gate.len().is_multiple_of(d) {
            return None;
        }
        if !h.len().is_multiple_of(gate.len()) {
            return None;
        }
        Some(GatedResidual {
            rows: h.len() / gate.len(),
            len: h.len(),
            h: SharedOut(h.as_mut_ptr()),
            gate,
            d,
            _h: std::marker::PhantomData,
        })
    }
}

impl Finish for GatedResidual<'_> {
    fn fits(&self, m: usize, n: usize) -> bool {
        n == self.d && self.len == m * n
    }

    fn finish(&self, _: Isa, row: usize, col0: usize, seg: &mut [f32]) {
        let (d, b) = (self.d, row / self.rows.max(1));
        let g = &self.gate[b * d + col0..b * d + col0 + seg.len()];
        // SAFETY: `fits` held (the output is `[len / d, d]`, as `h`), so row `row`, columns
        // `col0 .. col0 + seg.len()` lie inside `h`; the task calling this is the only one
        // given these rows and columns of the output, hence of `h`.
        let hs = unsafe { std::slice::from_raw_parts_mut(self.h.0.add(row * d + col0), seg.len()) };
        add_gated(hs, seg, g);
    }
}

/// Work done on the rows of a product's input by the task that packs them
/// ([`PackedMatrix::matmul_fused`](crate::PackedMatrix::matmul_fused)), before the product reads them.
pub trait Prepare: Sync {
    /// False for the identity (the rows are then packed as they are).
    const ACTS: bool = true;

    /// True if this applies to an `[m, k]` input.
    fn fits(&self, m: usize, k: usize) -> bool;

    /// Rows `row0 ..` of the input, `x` (whole rows), transformed into `out` (as long).
    fn prepare(&self, isa: Isa, row0: usize, x: &[f32], out: &mut [f32]);
}

impl Prepare for () {
    const ACTS: bool = false;

    fn fits(&self, _: usize, _: usize) -> bool {
        true
    }

    fn prepare(&self, _: Isa, _: usize, _: &[f32], _: &mut [f32]) {}
}

/// The layer norm and adaLN modulation of [`norm_modulate_rows`](crate::norm_modulate_rows) (the same function on each
/// row, so the same bits) as a [`Prepare`].
#[derive(Debug, Clone, Copy)]
pub struct NormModulate<'a> {
    d: usize,
    affine: Option<(&'a [f32], &'a [f32])>,
    eps: f32,
    shift: &'a [f32],
    scale: &'a [f32],
    /// Input rows per sample (per row of `shift`).
    rows: usize,
    /// Input rows in all.
    m: usize,
}

impl<'a> NormModulate<'a> {
    /// For an input of `m` rows of `d`, with [`norm_modulate_rows`](crate::norm_modulate_rows)' arguments; `None` if
    /// they do not fit together.
    pub fn new(
        m: usize,
        d: usize,
        affine: Option<(&'a [f32], &'a [f32])>,
        eps: f32,
        [shift, scale]: [&'a [f32]; 2],
    ) -> Option<Self> {
        if d == 0
            || shift.len() != scale.len()
            || !shift.len().is_multiple_of(d)
            || shift.is_empty()
            || !m.is_multiple_of(shift.len() / d)
            || affine.is_some_and(|(g, b)| g.len() != d || b.len() != d)
        {
            return None;
        }
        Some(NormModulate {
            d,
            affine,
            eps,
            shift,
            scale,
            rows: m / (shift.len() / d),
            m,
        })
    }

    /// Input row `r`, `x`, normalised and modulated with its sample's shift and scale into
    /// `o`, on the kernels of `isa` (portable if `None`).
    #[inline]
    pub(crate) fn row(&self, isa: Option<Isa>, r: usize, x: &[f32], o: &mut [f32]) {
        let (d, b) = (self.d, r / self.rows.max(1));
        let (sh, sc) = (
            &self.shift[b * d..(b + 1) * d],
            &self.scale[b * d..(b + 1) * d],
        );
        on_isa!(isa, norm_modulate(o, x, self.affine, self.eps, sh, sc));
    }
}

impl Prepare for NormModulate<'_> {
    fn fits(&self, m: usize, k: usize) -> bool {
        k == self.d && m == self.m
    }

    fn prepare(&self, isa: Isa, row0: usize, x: &[f32], out: &mut [f32]) {
        let d = self.d;
        for (i, (o, xr)) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)).enumerate() {
            self.row(Some(isa), row0 + i, xr, o);
        }
    }
}
