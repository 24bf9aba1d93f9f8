//! A memory budget for generation: the sampler's working set is estimated from the batch,
//! the frames and the model's widths before anything is allocated, and a batch that would not
//! fit is refused with the numbers (`generate --batch 100000` passed 8 GB of RSS in 38 s).
//!
//! The limit is `FLOWHOI_MEMORY_LIMIT_MB` when set, else half of the machine's memory
//! (`MemTotal` of `/proc/meminfo`; 8 GiB where that cannot be read).

use flowhoi_flow::dit::DitConfig;

/// The environment variable that sets the limit, in MiB.
pub const MEMORY_LIMIT_ENV: &str = "FLOWHOI_MEMORY_LIMIT_MB";

/// An estimate of the bytes one forward pass of `model` keeps alive for `batch` sequences of
/// `frames` frames, with the two passes of classifier-free guidance when `cfg`: per frame the
/// residual stream, the attention inputs and outputs and the feed-forward hidden layer
/// (`12·d + 2·ff` floats), per head the `frames × frames` attention scores, and the sampler's
/// own buffers (`x`, `x̂₁`, targets, masks, noises: `16·F` floats a frame).
///
/// # Example
/// ```
/// use flowhoi::flow::dit::DitConfig;
/// let paper = DitConfig::flowhoi_interaction();
/// let one = flowhoi::memory::estimate_bytes(&paper, 200, 1, true);
/// assert!(one > 1 << 20 && one < 1 << 30);
/// assert_eq!(flowhoi::memory::estimate_bytes(&paper, 200, 10, true), 10 * one);
/// ```
pub fn estimate_bytes(model: &DitConfig, frames: usize, batch: usize, cfg: bool) -> u64 {
    let (d, ff, h, f) = (
        model.latent_dim as u64,
        model.ff_size as u64,
        model.heads as u64,
        model.n_feats as u64,
    );
    let t = frames as u64;
    let passes = if cfg { 2 } else { 1 };
    let per_pass = t * (12 * d + 2 * ff) + h * t * t;
    let sampler = 16 * t * f;
    4 * (batch as u64) * (passes * per_pass + sampler)
}

/// The limit in bytes: [`MEMORY_LIMIT_ENV`] (MiB) when set, else half of `MemTotal`.
pub fn limit_bytes() -> u64 {
    if let Some(mb) = std::env::var(MEMORY_LIMIT_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
    {
        return mb.saturating_mul(1 << 20);
    }
    let total_kib = std::fs::read_to_string("/proc/meminfo").ok().and_then(|m| {
        m.lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
    });
    match total_kib {
        Some(k) => k.saturating_mul(1024) / 2,
        None => 8 << 30,
    }
}

/// Refuses a batch whose [`estimate_bytes`] is over [`limit_bytes`].
///
/// # Errors
/// A message with the estimate, the limit and the largest batch that fits.
pub fn check_batch(
    model: &DitConfig,
    frames: usize,
    batch: usize,
    cfg: bool,
) -> Result<(), String> {
    let need = estimate_bytes(model, frames, batch, cfg);
    let limit = limit_bytes();
    if need <= limit {
        return Ok(());
    }
    let one = estimate_bytes(model, frames, 1, cfg).max(1);
    let mib = |b: u64| b >> 20;
    Err(format!(
        "{batch} sequences of {frames} frames need about {} MiB, over the limit of {} MiB \
         (half the machine's memory, or ${MEMORY_LIMIT_ENV}); at most {} fit: use a smaller \
         `batch`, or several runs with different `seed`",
        mib(need),
        mib(limit),
        limit / one
    ))
}
