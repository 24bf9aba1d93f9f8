//! What a run is writing, so that an interrupted run leaves nothing behind.
//!
//! Every flowhoi writer stages its output: [`crate::npy::atomic_write`] writes a temporary file
//! beside the target and renames it into place, and a dataset writer fills a new directory
//! before its manifest makes it a dataset. This module keeps the list of what is staged at any
//! moment, so that:
//!
//! - a **signal handler** (the `flowhoi` CLI installs one for SIGINT, SIGTERM and SIGHUP) can
//!   remove all of it with [`remove_all`] before the process exits: after it, nothing staged
//!   survives, and any writer that tries to stage more is refused;
//! - the temporary files of a run that was **killed** (SIGKILL, a power cut: no handler runs)
//!   are swept by the next run that writes into the same directory ([`sweep_stale`], called by
//!   `atomic_write` once per directory and process).
//!
//! Temporary files are named `.flowhoi-<pid>-<random>.tmp`. A sweep removes only files of that
//! form whose process is gone (on Linux, no `/proc/<pid>`; elsewhere, unmodified for a day), so
//! that two runs writing into one directory never remove each other's files, and nothing a
//! user made is touched.
//!
//! # Example
//! ```
//! use flowhoi_hoi_repr::staging;
//! let dir = tempfile::tempdir()?;
//! // A temporary file left by a process that no longer exists.
//! let stale = dir.path().join(".flowhoi-999999999-abc123.tmp");
//! std::fs::write(&stale, b"half a file")?;
//! let mine = dir.path().join("notes.tmp");
//! std::fs::write(&mine, b"a user's file")?;
//! let swept = staging::sweep_stale(dir.path());
//! assert_eq!(swept, vec![stale.clone()]);
//! assert!(!stale.exists() && mine.exists());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// The prefix of every temporary file flowhoi writes.
pub const TEMP_PREFIX: &str = ".flowhoi-";
/// The suffix of every temporary file flowhoi writes.
pub const TEMP_SUFFIX: &str = ".tmp";

/// How a staged path is removed when the run is interrupted.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Staged {
    /// A temporary file: removed.
    File(PathBuf),
    /// A directory this run created: removed with everything in it.
    Dir(PathBuf),
    /// A directory that was empty when this run began to fill it: emptied, kept.
    Contents(PathBuf),
}

impl Staged {
    /// Removes the item now (a file; a directory with everything in it; a directory's
    /// contents), returning whether that succeeded. Errors are not reported: what cannot go
    /// is left as it is.
    pub fn remove(&self) -> bool {
        match self {
            Staged::File(p) => std::fs::remove_file(p).is_ok(),
            Staged::Dir(p) => std::fs::remove_dir_all(p).is_ok(),
            Staged::Contents(p) => {
                let Ok(entries) = std::fs::read_dir(p) else {
                    return false;
                };
                for e in entries.flatten() {
                    let q = e.path();
                    let _ = if q.is_dir() {
                        std::fs::remove_dir_all(&q)
                    } else {
                        std::fs::remove_file(&q)
                    };
                }
                true
            }
        }
    }
}

#[derive(Default)]
struct Registry {
    staged: BTreeSet<Staged>,
    swept_dirs: BTreeSet<PathBuf>,
    swept: Vec<PathBuf>,
    closing: bool,
}

static REGISTRY: Mutex<Registry> = Mutex::new(Registry {
    staged: BTreeSet::new(),
    swept_dirs: BTreeSet::new(),
    swept: Vec::new(),
    closing: false,
});

fn registry() -> MutexGuard<'static, Registry> {
    // A writer that panicked while holding the lock left the set as it was: still usable.
    REGISTRY.lock().unwrap_or_else(|e| e.into_inner())
}

/// Records `item` as staged until [`unstage`].
///
/// # Errors
/// [`std::io::ErrorKind::Interrupted`] once [`remove_all`] has run (the process is exiting on a
/// signal); `item` is removed at once then.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::staging::{self, Staged};
/// let dir = tempfile::tempdir()?;
/// let item = Staged::Dir(dir.path().join("unfinished"));
/// staging::stage(item.clone())?;
/// assert!(staging::is_staged(&item));
/// staging::unstage(&item);
/// assert!(!staging::is_staged(&item));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn stage(item: Staged) -> std::io::Result<()> {
    let mut r = registry();
    if r.closing {
        item.remove();
        return Err(std::io::Error::new(
            std::io::ErrorKind::Interrupted,
            "the process is exiting on a signal",
        ));
    }
    r.staged.insert(item);
    Ok(())
}

/// Forgets `item` (it was renamed into place, finished, or removed by its writer).
pub fn unstage(item: &Staged) {
    registry().staged.remove(item);
}

/// Whether `item` is staged now.
pub fn is_staged(item: &Staged) -> bool {
    registry().staged.contains(item)
}

/// Removes everything staged (files first, then directories) and refuses any later
/// [`stage`]; returns the number of items removed. For a signal handler, just before the
/// process exits.
pub fn remove_all() -> usize {
    let mut r = registry();
    r.closing = true;
    let items = std::mem::take(&mut r.staged);
    // `Staged`'s order puts files before directories.
    items.iter().filter(|i| i.remove()).count()
}

/// Whether [`remove_all`] has run (the process is exiting on a signal). It waits for a
/// removal in progress, so that a caller that sees `true` can exit knowing it is complete:
/// a main thread whose work failed because its staged files went should exit as interrupted,
/// not report that failure.
pub fn interrupted() -> bool {
    registry().closing
}

/// The stale temporary files removed so far by this process's sweeps, for a command to report.
pub fn swept() -> Vec<PathBuf> {
    registry().swept.clone()
}

/// A temporary file name for this process: `.flowhoi-<pid>-` is its prefix.
pub fn temp_prefix() -> String {
    format!("{TEMP_PREFIX}{}-", std::process::id())
}

/// The process id in a flowhoi temporary file name, if `name` is one.
fn temp_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix(TEMP_PREFIX)?.strip_suffix(TEMP_SUFFIX)?;
    let (pid, random) = rest.split_once('-')?;
    if random.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether the process that wrote `path` (with id `pid`) may still be running.
fn may_be_alive(pid: u32, path: &Path) -> bool {
    if pid == std::process::id() {
        return true;
    }
    let proc = Path::new("/proc");
    if proc.join("self").exists() {
        return proc.join(pid.to_string()).exists();
    }
    // No process table to ask: a file untouched for a day is taken to be abandoned.
    let day = std::time::Duration::from_secs(24 * 3600);
    std::fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok())
        .is_none_or(|age| age < day)
}

/// Removes from `dir` the flowhoi temporary files (`.flowhoi-<pid>-*.tmp`) whose process is
/// gone, and returns their paths. Other files, and the temporary files of live processes, are
/// never touched. Errors (an unreadable directory, a file that will not go) skip the item.
pub fn sweep_stale(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(temp_pid) else {
            continue;
        };
        let path = e.path();
        let is_file = e.file_type().is_ok_and(|t| t.is_file());
        if is_file && !may_be_alive(pid, &path) && std::fs::remove_file(&path).is_ok() {
            removed.push(path);
        }
    }
    removed.sort();
    registry().swept.extend(removed.iter().cloned());
    removed
}

/// [`sweep_stale`] on `dir` once per process (later calls for the same directory do nothing).
pub fn sweep_stale_once(dir: &Path) {
    let key = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    if !registry().swept_dirs.insert(key) {
        return;
    }
    sweep_stale(dir);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_parse_only_in_their_own_form() {
        assert_eq!(temp_pid(".flowhoi-123-abc.tmp"), Some(123));
        for name in [
            ".flowhoi-123-.tmp",
            ".flowhoi--abc.tmp",
            ".flowhoi-12x-abc.tmp",
            ".flowhoi-123-abc.npy",
            "flowhoi-123-abc.tmp",
            ".tmpAbCd12",
            ".flowhoi-99999999999-a.tmp",
        ] {
            assert_eq!(temp_pid(name), None, "{name}");
        }
    }

    #[test]
    fn a_live_process_files_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let own = dir.path().join(format!("{}x.tmp", temp_prefix()));
        std::fs::write(&own, b"mine").unwrap();
        // pid 1 is always running on Linux.
        let init = dir.path().join(".flowhoi-1-x.tmp");
        std::fs::write(&init, b"init's").unwrap();
        let d = dir.path().join(".flowhoi-999999999-d.tmp");
        std::fs::create_dir(&d).unwrap();
        assert!(sweep_stale(dir.path()).is_empty());
        assert!(own.exists() && init.exists() && d.exists());
    }

    #[test]
    fn staged_items_go_files_first() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("out");
        std::fs::create_dir(&sub).unwrap();
        let f = sub.join("a.tmp");
        std::fs::write(&f, b"x").unwrap();
        let items = [Staged::Dir(sub.clone()), Staged::File(f.clone())];
        let mut sorted = items.to_vec();
        sorted.sort();
        assert_eq!(sorted[0], Staged::File(f.clone()));
        let empty = dir.path().join("kept");
        std::fs::create_dir(&empty).unwrap();
        std::fs::write(empty.join("inner"), b"y").unwrap();
        assert!(Staged::Contents(empty.clone()).remove());
        assert!(empty.exists() && std::fs::read_dir(&empty).unwrap().next().is_none());
        assert!(Staged::File(f.clone()).remove() && Staged::Dir(sub.clone()).remove());
        assert!(!sub.exists());
    }
}
