//! Retargets a synthetic MANO sequence (open hand to fist, with wrist motion) to the Allegro
//! hand, whole-trajectory and streaming, and prints a JSON report: per-link errors, joint jerk,
//! timings and convergence. Also writes the results and the keypoints for
//! `scripts/compare_dex_retargeting.py`.
//!
//! ```text
//! cargo run --release -p flowhoi-retarget --example retarget_mano -- [--frames 200] [--side right|left] [--out target/retarget]
//! ```

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::npy::{NpyArray, write_npy};
use flowhoi_retarget::hand::mean_joint_jerk;
use flowhoi_retarget::{HandRetargeter, RetargetConfig, allegro, synthetic};

fn main() -> anyhow::Result<()> {
    let mut frames = 200usize;
    let mut side = Hand::Right;
    let mut out = PathBuf::from("target/retarget");
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--frames" => frames = args.next().context("--frames N")?.parse()?,
            "--side" => {
                side = match args.next().as_deref() {
                    Some("right") => Hand::Right,
                    Some("left") => Hand::Left,
                    other => bail!("--side right|left, got {other:?}"),
                }
            }
            "--out" => out = args.next().context("--out DIR")?.into(),
            other => bail!("unknown argument {other}"),
        }
    }
    std::fs::create_dir_all(&out)?;
    let targets = synthetic::embedded_open_to_fist(side, frames)?;
    let config = RetargetConfig::default();
    let solver = HandRetargeter::new(allegro::hand(side)?, config.clone())?;

    let best_of = |f: &dyn Fn() -> anyhow::Result<flowhoi_retarget::Retargeted>| {
        let mut best = f64::INFINITY;
        let mut last = None;
        for _ in 0..3 {
            let t0 = Instant::now();
            let r = f()?;
            best = best.min(t0.elapsed().as_secs_f64());
            last = Some(r);
        }
        anyhow::Ok((best, last.context("no run")?))
    };
    let (t_whole, whole) = best_of(&|| Ok(solver.solve_trajectory(&targets)?))?;
    let (t_stream, stream) = best_of(&|| Ok(solver.solve_streaming(&targets)?))?;

    // Keypoints for the dex-retargeting comparison: world frame, scaled about the wrist.
    let s = config.keypoint_scale;
    let mut scaled = Vec::with_capacity(frames * 63);
    for f in targets.frames() {
        for k in f {
            for c in 0..3 {
                scaled.push(f[0][c] + s * (k[c] - f[0][c]));
            }
        }
    }
    write_npy(
        out.join("keypoints_scaled.npy"),
        &NpyArray::new(vec![frames, 21, 3], scaled)?,
    )?;
    whole.write_npz(out.join("retarget.npz"))?;
    whole.write_json(out.join("retarget.json"))?;

    let per_link = |r: &flowhoi_retarget::Retargeted| -> serde_json::Value {
        r.mapped_links
            .iter()
            .zip(r.mean_error_per_keypoint())
            .map(|(l, e)| (l.clone(), serde_json::json!(e * 1000.0)))
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    let stream_iters: usize = stream.reports.iter().map(|r| r.iterations).sum();
    let report = serde_json::json!({
        "frames": frames,
        "side": side.name(),
        "whole_trajectory": {
            "ms_total": t_whole * 1e3,
            "ms_per_frame": t_whole * 1e3 / frames as f64,
            "iterations": whole.reports[0].iterations,
            "converged": whole.reports[0].converged,
            "mean_keypoint_error_mm": whole.mean_keypoint_error() * 1e3,
            "per_link_error_mm": per_link(&whole),
            "joint_jerk_rad_s3": mean_joint_jerk(&whole.joints, 30.0),
        },
        "streaming": {
            "ms_total": t_stream * 1e3,
            "ms_per_frame": t_stream * 1e3 / frames as f64,
            "iterations_total": stream_iters,
            "mean_keypoint_error_mm": stream.mean_keypoint_error() * 1e3,
            "per_link_error_mm": per_link(&stream),
            "joint_jerk_rad_s3": mean_joint_jerk(&stream.joints, 30.0),
        },
        "outputs": out.display().to_string(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
