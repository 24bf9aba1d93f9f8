//! The rule every command's outputs follow, checked before any work starts: an output is never
//! one of the command's inputs or inside an input directory (not even with `--force`), and an
//! existing file is not replaced unless the user says `--force`.

use std::path::{Path, PathBuf};

/// An output path the command may not write.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", path.display())]
pub struct OutputError {
    /// The output.
    pub path: PathBuf,
    /// Why it is refused.
    pub reason: String,
}

/// `path` made absolute with its existing part resolved (symbolic links, `..`), so that two
/// spellings of one file compare equal whether or not it exists yet.
fn resolved(path: &Path) -> PathBuf {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(c) = existing.canonicalize() {
            let mut out = c;
            out.extend(rest.iter().rev());
            return out;
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return abs,
        }
    }
}

/// Checks `outputs` against `inputs` (files or directories the command reads).
///
/// # Errors
/// [`OutputError`] naming the output and the input it would overwrite or lie inside, two
/// outputs that are one file, or, without `force`, an output that already exists.
///
/// # Example
/// ```
/// use flowhoi::outputs::check_outputs;
/// let dir = tempfile::tempdir()?;
/// let data = dir.path().join("dataset");
/// std::fs::create_dir(&data)?;
/// // A report inside the dataset it evaluates is refused, --force or not.
/// let e = check_outputs(&[data.join("manifest.json")], &[&data], true).unwrap_err();
/// assert!(e.reason.contains("inside"));
/// assert!(check_outputs(&[dir.path().join("report.json")], &[&data], false).is_ok());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn check_outputs(
    outputs: &[PathBuf],
    inputs: &[&Path],
    force: bool,
) -> Result<(), OutputError> {
    let ins: Vec<(PathBuf, &Path)> = inputs.iter().map(|p| (resolved(p), *p)).collect();
    let mut seen: std::collections::HashSet<PathBuf> =
        std::collections::HashSet::with_capacity(outputs.len());
    for out in outputs {
        let r = resolved(out);
        let refuse = |reason: String| OutputError {
            path: out.clone(),
            reason,
        };
        for (input, given) in &ins {
            if r == *input {
                return Err(refuse(format!(
                    "is an input ({}); choose another output",
                    given.display()
                )));
            }
            if r.starts_with(input) {
                return Err(refuse(format!(
                    "lies inside the input {}; choose an output outside it",
                    given.display()
                )));
            }
        }
        if !force && r.exists() {
            return Err(refuse(
                "exists; pass `force` to replace it, or choose another output".into(),
            ));
        }
        if !seen.insert(r) {
            return Err(refuse("is written twice by this command".into()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spellings_of_one_file_are_one_file() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("d");
        std::fs::create_dir(&data).unwrap();
        let input = data.join("x.npy");
        std::fs::write(&input, b"x").unwrap();
        let other = data.join("..").join("d").join("x.npy");
        let e = check_outputs(&[other], &[&input], true).unwrap_err();
        assert!(e.reason.contains("is an input"), "{e}");
        let twice = [dir.path().join("r.png"), dir.path().join("r.png")];
        assert!(check_outputs(&twice, &[], false).is_err());
        std::fs::write(dir.path().join("old.json"), b"{}").unwrap();
        let old = [dir.path().join("old.json")];
        assert!(check_outputs(&old, &[], false).is_err());
        assert!(check_outputs(&old, &[], true).is_ok());
    }
}
