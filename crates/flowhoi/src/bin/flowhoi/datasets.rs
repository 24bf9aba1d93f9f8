//! The CLI's dataset commands that are more than a call: `preprocess-grab` (whole or one
//! shard), and the merges of shards (`preprocess-grab --merge`, `eval --merge`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use flowhoi::data::preprocess::{
    PreprocessConfig, preprocess_shard_with_progress, write_grab_dataset,
};
use flowhoi::data::shard::Shard;
use flowhoi::eval::plot_distributions;
use flowhoi::outputs::check_outputs;

use crate::{Bars, HandArgs};

/// `flowhoi preprocess-grab --merge`: the shard datasets of one conversion as the dataset of
/// the whole.
pub(crate) fn merge_datasets(parts: &[PathBuf], out: &Path) -> anyhow::Result<ExitCode> {
    if parts.iter().any(|p| p == out) {
        bail!("--out {} is one of the --merge inputs", out.display());
    }
    let t = std::time::Instant::now();
    let m = flowhoi::data::preprocess::merge_grab_shards(out, parts)?;
    println!(
        "{} shards merged: {} sequences written to {} in {:.1} s",
        parts.len(),
        m.sequences.len(),
        out.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn preprocess(
    grab: PathBuf,
    hand_args: &HandArgs,
    out: PathBuf,
    mirror: bool,
    canon: bool,
    shard: Shard,
) -> anyhow::Result<ExitCode> {
    let config = PreprocessConfig {
        canonicalize: canon,
        ..PreprocessConfig::default()
    };
    if flowhoi::hands::mano_dir(hand_args.mano.as_deref()).is_none() {
        bail!(
            "preprocess-grab needs the MANO models GRAB is posed with: --mano DIR (holding \
             MANO_RIGHT.pkl and MANO_LEFT.pkl) or FLOWHOI_MANO_DIR"
        );
    }
    let hands = hand_args.load()?;
    eprintln!("hand models: {}", hands.record().describe());
    let bars = Bars::new();
    let report = preprocess_shard_with_progress(&grab, &hands, &config, shard, &bars);
    bars.finish();
    let report = report?;
    let manifest = write_grab_dataset(&out, &grab, &report, &hands, &config, mirror)?;
    let what = if shard.is_whole() {
        String::new()
    } else {
        format!(" (shard {shard} of the GRAB files)")
    };
    println!(
        "{} sequences written to {}{what}",
        manifest.sequences.len(),
        out.display()
    );
    if report.failures.is_empty() {
        return Ok(ExitCode::SUCCESS);
    }
    eprintln!(
        "{} files failed (listed in manifest.json too):",
        report.failures.len()
    );
    for (p, e) in &report.failures {
        eprintln!("  {}: {e}", p.display());
    }
    Ok(ExitCode::from(2))
}

/// `flowhoi eval --merge`: the shards' JSON reports, in the order given, as one report (and
/// its distributions plot).
pub(crate) fn merge_reports(
    parts: &[PathBuf],
    out: &Path,
    plot: &Path,
    force: bool,
) -> anyhow::Result<ExitCode> {
    let inputs: Vec<&Path> = parts.iter().map(PathBuf::as_path).collect();
    check_outputs(&[out.to_path_buf(), plot.to_path_buf()], &inputs, force)?;
    let reports = parts
        .iter()
        .map(flowhoi::metrics::report::EvalReport::read)
        .collect::<Result<Vec<_>, _>>()?;
    let report = flowhoi::metrics::report::EvalReport::merge(reports)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    report.write(out)?;
    flowhoi::export::sheet::write_png(plot, &plot_distributions(&report)?)?;
    eprintln!(
        "{} reports, {} sequences: {}; distributions: {}",
        parts.len(),
        report.rows.len(),
        out.display(),
        plot.display()
    );
    println!("{}", report.to_json()?);
    Ok(ExitCode::SUCCESS)
}
