//! Which instruction set the kernels run on: detected once per process from the CPU and the
//! `FLOWHOI_KERNELS` environment variable (`off`/`portable`, `avx2`, or the widest).

/// An instruction set the vector kernels are compiled for, which this CPU has.
///
/// Only this crate makes one (from the CPU's features, [`Isa::current`]), so holding a value
/// is the proof that its kernels may run: the [`Finish`](crate::Finish) and
/// [`Prepare`](crate::Prepare) hooks receive it to run their own loops on the same kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Isa(pub(crate) Kind);

/// The instruction sets (see [`Isa`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// AVX-512F and FMA: a 12 × 32 register tile.
    Avx512,
    /// AVX2 and FMA: four 6 × 16 register tiles per 12 × 32 tile.
    Avx2,
}

impl Isa {
    /// AVX-512F and FMA (a value for tests that checked [`Isa::detected`]).
    pub(crate) const AVX512: Isa = Isa(Kind::Avx512);
    /// AVX2 and FMA.
    pub(crate) const AVX2: Isa = Isa(Kind::Avx2);

    /// The instruction set of this process's kernels, chosen once from the CPU and
    /// `FLOWHOI_KERNELS`; `None` where the portable code runs.
    pub fn current() -> Option<Isa> {
        isa()
    }

    /// True if this CPU has the instruction set.
    pub(crate) fn detected(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let fma = std::arch::is_x86_feature_detected!("fma");
            match self.0 {
                Kind::Avx512 => fma && std::arch::is_x86_feature_detected!("avx512f"),
                Kind::Avx2 => fma && std::arch::is_x86_feature_detected!("avx2"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = self;
            false
        }
    }

    /// The instruction set for a `FLOWHOI_KERNELS` value: `off` (or `portable`) none, `avx2`
    /// AVX2 where the CPU has it, anything else (or unset) the widest the CPU has.
    pub(crate) fn choose(request: Option<&str>) -> Option<Isa> {
        let request = request.map(|r| r.trim().to_ascii_lowercase());
        match request.as_deref() {
            Some("off" | "portable" | "none") => None,
            Some("avx2") => Isa::AVX2.detected().then_some(Isa::AVX2),
            _ => [Isa::AVX512, Isa::AVX2].into_iter().find(|i| i.detected()),
        }
    }

    /// `"avx512"` or `"avx2"`.
    pub fn name(self) -> &'static str {
        match self.0 {
            Kind::Avx512 => "avx512",
            Kind::Avx2 => "avx2",
        }
    }
}

/// The instruction set of this process's kernels, chosen once from the CPU and
/// `FLOWHOI_KERNELS`.
pub(crate) fn isa() -> Option<Isa> {
    static CHOICE: std::sync::OnceLock<Option<Isa>> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| Isa::choose(std::env::var("FLOWHOI_KERNELS").ok().as_deref()))
}

/// The instruction set the host kernels run on in this process: `Some("avx512")`,
/// `Some("avx2")`, or `None` where the CPU has neither (or `FLOWHOI_KERNELS=off`) and callers
/// take their portable path.
pub fn instruction_set() -> Option<&'static str> {
    isa().map(Isa::name)
}

/// Runs `$f` compiled for `isa` (an `Option<Isa>`; the `compiled_for!` modules), or the
/// portable `$f` of the same name and arguments for `None`.
macro_rules! on_isa {
    ($isa:expr, $f:ident($($arg:expr),* $(,)?)) => {{
        #[cfg(target_arch = "x86_64")]
        let r = match $isa {
            // SAFETY: an `Isa` value comes from `isa()` (or a test that checked
            // `detected()`), so the CPU has its instruction set.
            Some($crate::isa::Isa::AVX512) => unsafe { $crate::wide::wide_avx512::$f($($arg),*) },
            // SAFETY: as above.
            Some($crate::isa::Isa::AVX2) => unsafe { $crate::wide::wide_avx2::$f($($arg),*) },
            None => $f($($arg),*),
        };
        #[cfg(not(target_arch = "x86_64"))]
        let r = {
            let _: Option<$crate::isa::Isa> = $isa;
            $f($($arg),*)
        };
        r
    }};
}
