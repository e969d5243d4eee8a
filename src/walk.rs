//! The clip-folder walker of batch exports: which files under a folder
//! are clips, found without hanging or repeating.
//!
//! - Directory symlinks are followed, but every directory (by device and
//!   inode) is visited once: a loop (`ln -s . d/a`) or a second link to a
//!   folder adds nothing.
//! - Only regular files are clips (a symlink to one counts): a FIFO or a
//!   link to `/dev/zero` named `x.npz` is reported and skipped, never opened.
//! - A subfolder or entry that cannot be read is reported and skipped; the
//!   rest of the batch goes on. Only an unreadable top folder is an error.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// What [`find_clips`] found.
#[derive(Debug, Clone, Default)]
pub struct ClipWalk {
    /// Clips (`.npz`, `.smpl`), sorted.
    pub clips: Vec<PathBuf>,
    /// Paths that look like clips or folders but were skipped, with why.
    pub skipped: Vec<(PathBuf, String)>,
}

/// Every clip under `dir`; AMASS's per-subject `shape.npz` (betas only)
/// is not a clip and is left out.
pub fn find_clips(dir: &Path) -> Result<ClipWalk> {
    let mut walk = ClipWalk::default();
    let mut seen: HashSet<(u64, u64)> = HashSet::new();
    let root = std::fs::metadata(dir).map_err(|e| Error::io(dir, e))?;
    if !root.is_dir() {
        return Err(Error::Usage(format!("{}: not a folder", dir.display())));
    }
    seen.insert(dir_id(&root));
    let mut stack = vec![dir.to_path_buf()];
    let mut first = true;
    while let Some(d) = stack.pop() {
        let entries = match std::fs::read_dir(&d) {
            Ok(e) => e,
            Err(e) if first => return Err(Error::io(&d, e)),
            Err(e) => {
                walk.skipped
                    .push((d.clone(), format!("{}: folder not read: {e}", d.display())));
                continue;
            }
        };
        first = false;
        for e in entries {
            let p = match e {
                Ok(e) => e.path(),
                Err(e) => {
                    walk.skipped
                        .push((d.clone(), format!("entry not read: {e}")));
                    continue;
                }
            };
            let is_clip_name = matches!(crate::model::extension(&p).as_str(), "npz" | "smpl")
                && p.file_name().is_some_and(|n| n != "shape.npz");
            // Follows symlinks: what the path leads to decides.
            let meta = match std::fs::metadata(&p) {
                Ok(m) => m,
                Err(e) => {
                    if is_clip_name {
                        walk.skipped
                            .push((p.clone(), format!("{}: not read: {e}", p.display())));
                    }
                    continue;
                }
            };
            if meta.is_dir() {
                if seen.insert(dir_id(&meta)) {
                    stack.push(p);
                }
            } else if is_clip_name {
                if meta.is_file() {
                    walk.clips.push(p);
                } else {
                    let why = format!(
                        "{}: not a regular file (FIFO, socket or device)",
                        p.display()
                    );
                    walk.skipped.push((p, why));
                }
            }
        }
    }
    walk.clips.sort();
    walk.skipped.sort();
    Ok(walk)
}

#[cfg(unix)]
fn dir_id(m: &std::fs::Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    (m.dev(), m.ino())
}

#[cfg(not(unix))]
fn dir_id(_: &std::fs::Metadata) -> (u64, u64) {
    // Without inodes every folder counts as new; no symlink loops to guard.
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    (0, N.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
}

/// The output of each clip: `out_dir/<path relative to clips_dir>.<ext>`.
/// Two clips that would write one file (`a.npz` and `a.smpl`) are an error
/// naming both, before anything is converted.
pub fn output_paths(
    clips: &[PathBuf],
    clips_dir: &Path,
    out_dir: &Path,
    ext: &str,
) -> Result<Vec<PathBuf>> {
    let mut by_out: BTreeMap<PathBuf, &Path> = BTreeMap::new();
    let mut outs = Vec::with_capacity(clips.len());
    for clip in clips {
        let rel = clip.strip_prefix(clips_dir).unwrap_or(clip);
        let out = out_dir.join(rel).with_extension(ext);
        if let Some(other) = by_out.insert(out.clone(), clip) {
            return Err(Error::Usage(format!(
                "{} and {} would both be written to {}; rename one of them",
                other.display(),
                clip.display(),
                out.display()
            )));
        }
        outs.push(out);
    }
    Ok(outs)
}
