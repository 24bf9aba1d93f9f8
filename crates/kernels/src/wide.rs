//! The row-wise kernels compiled once per instruction set (`on_isa!` picks one).

/// The row-wise kernels compiled for one instruction set, so that their loops vectorise to
/// its width: each is the portable function of the same name, with the target features on.
macro_rules! compiled_for {
    ($module:ident, $features:literal, $isa:ident) => {
        #[cfg(target_arch = "x86_64")]
        pub(crate) mod $module {
            use crate::attention::{AttendHeads, AttendScratch, HeadRows};
            use crate::isa::Isa;

            /// [`crate::math::gate`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn gate(
                o: &mut [f32],
                a: &[f32],
                g: &[f32],
                act: &impl Fn(f32) -> f32,
            ) {
                crate::math::gate(o, a, g, act);
            }

            /// [`crate::math::map`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn map(c: &mut [f32], act: &impl Fn(f32) -> f32) {
                crate::math::map(c, act);
            }

            /// [`crate::norm::rms`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn rms(o: &mut [f32], x: &[f32], w: &[f32], eps: f32) {
                crate::norm::rms(o, x, w, eps);
            }

            /// [`crate::norm::norm_modulate`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn norm_modulate(
                o: &mut [f32],
                x: &[f32],
                affine: Option<(&[f32], &[f32])>,
                eps: f32,
                shift: &[f32],
                scale: &[f32],
            ) {
                crate::norm::norm_modulate(o, x, affine, eps, shift, scale);
            }

            /// [`crate::gemm::pack::pack_tile`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn pack_tile(at: &mut [f32], x: &[f32], k: usize) {
                crate::gemm::pack::pack_tile(at, x, k);
            }

            /// [`crate::attention::attend_in`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn attend_in(
                isa: Isa,
                scratch: &mut AttendScratch,
                out: &mut [f32],
                heads: AttendHeads<'_>,
                scale: f32,
                bias: &[f32],
                key_bias: &[f32],
            ) -> Option<()> {
                crate::attention::attend_in(isa, scratch, out, heads, scale, bias, key_bias)
            }

            /// [`crate::attention::attend_packed`] ([`crate::attention::attend`] if it cannot run).
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            #[allow(clippy::too_many_arguments)]
            pub(crate) unsafe fn attend(
                out: &mut [f32],
                q: HeadRows<'_>,
                k: HeadRows<'_>,
                v: HeadRows<'_>,
                lens: (usize, usize),
                d_head: usize,
                scale: f32,
                bias: &[f32],
                key_bias: &[f32],
            ) {
                if crate::attention::attend_packed(
                    Isa::$isa,
                    out,
                    q,
                    k,
                    v,
                    lens,
                    d_head,
                    scale,
                    bias,
                    key_bias,
                )
                .is_none()
                {
                    crate::attention::attend(out, q, k, v, lens, d_head, scale, bias, key_bias);
                }
            }
        }
    };
}

compiled_for!(wide_avx512, "avx512f,fma", AVX512);
compiled_for!(wide_avx2, "avx2,fma", AVX2);
