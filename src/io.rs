//! File input and output rules, in one place.
//!
//! - Outputs never exist half-written: every file is written to a
//!   temporary name next to the target (`.NAME.tmp-PID-SEQ`, unique per
//!   write) and renamed into place when complete ([`write_atomic`]).
//!   A command that writes several files ([`OutputSet`]) commits all of
//!   them or none, and on failure leaves the previous set untouched.
//! - Temporary files are registered while they exist; the one process-wide
//!   SIGINT/SIGTERM handler (installed with the first registration) removes
//!   them and exits with status 130/143, promptly, as the default action
//!   would. Temporaries of a killed run (`kill -9`, power loss) are
//!   recognised by their name and dead process id and removed by the next
//!   run that writes the same output.
//! - An output may not be one of the command's inputs or another of its
//!   outputs ([`refuse_overwrite`], by inode where the file exists).
//! - Inputs are opened only when they are regular files and read with a
//!   size limit ([`read_input`]): a FIFO or `/dev/zero` is an error, not a
//!   hang.

use std::collections::BTreeSet;
use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, Once};

use crate::error::{Error, Result};

// ---------------------------------------------------------------- inputs

/// A zeroed `Vec` of `n` values in newly mapped memory, which on Linux is
/// asked to be backed by transparent huge pages (`madvise`, ignored where
/// they are off): one page fault per 2 MiB instead of per 4 KiB when it is
/// first written. For large buffers that are filled right away.
pub fn fresh_vec<T: bytemuck::Zeroable + Clone>(n: usize) -> Vec<T> {
    // vec! of zeros allocates zeroed memory (fresh pages for large sizes,
    // not yet touched), so the advice comes before the first fault.
    let mut v = vec![T::zeroed(); n];
    advise_huge(v.as_mut_ptr().cast::<u8>(), n * std::mem::size_of::<T>());
    v
}

/// Ask for transparent huge pages on the whole 2 MiB pages inside
/// `ptr..ptr + len` (Linux; a no-op elsewhere, and below 4 MiB).
#[allow(unused_variables)]
fn advise_huge(ptr: *mut u8, len: usize) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        const MADV_HUGEPAGE: i32 = 14;
        extern "C" {
            fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
        }
        if len < 2 * HUGE {
            return;
        }
        let start = (ptr as usize).next_multiple_of(HUGE);
        let end = (ptr as usize + len) / HUGE * HUGE;
        if end > start {
            // SAFETY: the range lies inside the caller's allocation and the
            // advice changes only how its pages are backed, never their
            // contents; a failure (e.g. no THP support) is harmless.
            unsafe {
                madvise(start as *mut std::ffi::c_void, end - start, MADV_HUGEPAGE);
            }
        }
    }
}

/// Open an input file of at most `limit` bytes to read it in place, with
/// its length; the checks of [`read_input`].
pub fn open_input(path: &Path, limit: u64) -> Result<(File, u64)> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::Unsupported {
            path: path.to_path_buf(),
            detail: "not a regular file (a folder, FIFO, socket or device is never read)".into(),
        });
    }
    crate::model::limits::Limits::check(path, "the file", meta.len(), limit)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    crate::model::limits::Limits::check(path, "the file", len, limit)?;
    Ok((file, len))
}

/// A whole input file in memory: mapped from the page cache where the
/// platform can, else read into a buffer ([`map_input`]).
pub enum Input {
    /// The file's pages, mapped read-only.
    #[cfg(unix)]
    Mapped(memmap2::Mmap),
    /// The file's bytes, read.
    Read(Vec<u8>),
}

impl std::ops::Deref for Input {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            #[cfg(unix)]
            Input::Mapped(m) => m,
            Input::Read(v) => v,
        }
    }
}

/// A whole input file of at most `limit` bytes, for a parser that reads it
/// once: on Unix the file is mapped (its page-cache pages are read in
/// place: no buffer to allocate, clear and copy into), else, or where
/// mapping fails, read as by [`read_input`]. Only regular files are
/// opened, as there.
pub fn map_input(path: &Path, limit: u64) -> Result<Input> {
    #[cfg(unix)]
    {
        let (file, len) = open_input(path, limit)?;
        if len > 0 {
            // SAFETY: the map is private and read-only and nothing here
            // writes the file. Another program truncating the file while it
            // is parsed would make reads past the new end fault, as with
            // any mapped file; every byte read is checked by the parser like
            // any other input (a hostile file is handled the same either way).
            if let Ok(m) = unsafe { memmap2::Mmap::map(&file) } {
                if m.len() as u64 == len {
                    return Ok(Input::Mapped(m));
                }
            }
        }
    }
    read_input(path, limit).map(Input::Read)
}

/// Read a whole input file of at most `limit` bytes. Only regular files
/// (after following symlinks) are opened, so a FIFO, a device such as
/// `/dev/zero` or a folder is an error naming the path.
pub fn read_input(path: &Path, limit: u64) -> Result<Vec<u8>> {
    let (mut file, len) = open_input(path, limit)?;
    // One fresh buffer of the file's size (huge pages for a large file),
    // then whatever a file that grew since holds beyond it, within the limit.
    let mut bytes = fresh_vec::<u8>(len as usize);
    file.read_exact(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    file.take(limit.saturating_add(1).saturating_sub(len))
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    crate::model::limits::Limits::check(path, "the file", bytes.len() as u64, limit)?;
    Ok(bytes)
}

// ---------------------------------------------------------------- outputs

/// Refuse a command whose output is one of its inputs or another of its
/// outputs: `inputs` and `outputs` are (what it is, path), e.g.
/// `("--pose", p)`; the error names both.
pub fn refuse_overwrite(inputs: &[(&str, &Path)], outputs: &[(&str, &Path)]) -> Result<()> {
    let ids: Vec<Option<FileId>> = outputs.iter().map(|(_, p)| FileId::of(p)).collect();
    for (i, (what, out)) in outputs.iter().enumerate() {
        let Some(id) = &ids[i] else { continue };
        for (in_what, input) in inputs {
            if FileId::of(input).as_ref() == Some(id) {
                return Err(Error::Usage(format!(
                    "{}: the output ({what}) is the input {} ({in_what}); refusing to overwrite an input",
                    out.display(),
                    input.display()
                )));
            }
        }
        for (j, (other_what, other)) in outputs.iter().enumerate().skip(i + 1) {
            if ids[j].as_ref() == Some(id) {
                return Err(Error::Usage(format!(
                    "{}: two outputs are the same file ({what} and {other_what}: {})",
                    out.display(),
                    other.display()
                )));
            }
        }
    }
    Ok(())
}

/// What identifies a file: its inode where it exists, else its canonical
/// folder and name.
#[derive(Debug, PartialEq, Eq)]
enum FileId {
    #[cfg(unix)]
    Inode(u64, u64),
    Path(PathBuf),
}

impl FileId {
    fn of(p: &Path) -> Option<FileId> {
        #[cfg(unix)]
        if let Ok(m) = std::fs::metadata(p) {
            use std::os::unix::fs::MetadataExt;
            return Some(FileId::Inode(m.dev(), m.ino()));
        }
        if let Ok(c) = p.canonicalize() {
            return Some(FileId::Path(c));
        }
        let name = p.file_name()?;
        let parent = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        Some(FileId::Path(parent.canonicalize().ok()?.join(name)))
    }
}

/// Write `path` through `fill`; on any error the temporary file is removed
/// and `path` is untouched.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    let tmp = Temp::new(path, TEMP)?;
    fill_file(path, &tmp.path, fill)?;
    std::fs::rename(&tmp.path, path).map_err(|e| Error::io(path, e))?;
    tmp.disarm();
    Ok(())
}

/// Write `bytes` to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).map_err(|e| Error::io(path, e)))
}

/// Map an I/O error while writing to `path`.
pub fn werr(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

/// Create `tmp`, run `fill` and flush it to the operating system. Errors
/// name `path` (the output the user asked for), never the temporary name.
///
/// The file is closed with its error checked, and not forced to the disk
/// (no `fsync`): while the system runs, the rename makes a finished output
/// appear whole or not at all to every program, and a failed or
/// interrupted run leaves none, which is the promise. After a power cut in
/// the seconds after a run, a just-written output may be empty or cut and
/// a replaced one lost, as for any program that does not sync (numpy's
/// `save`, Blender's exporters). Syncing would cost the disk's write time
/// on every run: 0.17–0.19 s for an 82 MB output on the README's machine.
fn fill_file<F>(path: &Path, tmp: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    let rename = |e: Error| match e {
        Error::Io { path: p, cause } if p == tmp => Error::io(path, cause),
        other => other,
    };
    let file = File::create(tmp).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::new(file);
    fill(&mut w).map_err(rename)?;
    w.flush().map_err(|e| Error::io(path, e))?;
    let file = w
        .into_inner()
        .map_err(|e| Error::io(path, e.into_error()))?;
    close_checked(file).map_err(|e| Error::io(path, e))
}

/// Close `file` and report the error a drop would ignore: on network and
/// other file systems that write back on close (NFS, FUSE, a full quota),
/// a failed write can first show here.
fn close_checked(file: File) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::fd::IntoRawFd;
        extern "C" {
            fn close(fd: i32) -> i32;
        }
        let fd = file.into_raw_fd();
        // SAFETY: `into_raw_fd` gave up ownership of `fd`, which is closed
        // exactly once, here. After EINTR Linux has closed it already.
        if unsafe { close(fd) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e);
            }
        }
        Ok(())
    }
    #[cfg(not(unix))]
    {
        drop(file);
        Ok(())
    }
}

/// Several outputs of one command (e.g. a VAT's `.exr`, `.json` and
/// `.rest.obj`, or `pose`'s vertices and joints) committed together:
/// each is written to a temporary name first; [`OutputSet::commit`]
/// moves the previous files aside, renames every new one into place and
/// only then deletes the old ones, restoring them if any step fails.
/// Dropped without a commit, the set removes its temporaries and leaves
/// every previous output as it was.
#[derive(Debug, Default)]
pub struct OutputSet {
    staged: Vec<(PathBuf, Temp)>,
}

impl OutputSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stage the file `path`, written by `fill`.
    pub fn file<F>(&mut self, path: &Path, fill: F) -> Result<()>
    where
        F: FnOnce(&mut BufWriter<File>) -> Result<()>,
    {
        self.check_new(path)?;
        let tmp = Temp::new(path, TEMP)?;
        fill_file(path, &tmp.path, fill)?;
        self.staged.push((path.to_path_buf(), tmp));
        Ok(())
    }

    /// Stage the file `path` written by the caller: returns the temporary
    /// path to write (with any writer); it replaces `path` at commit.
    pub fn path(&mut self, path: &Path) -> Result<PathBuf> {
        self.check_new(path)?;
        let tmp = Temp::new(path, TEMP)?;
        let inside = tmp.path.clone();
        self.staged.push((path.to_path_buf(), tmp));
        Ok(inside)
    }

    /// Stage the folder `path`: returns an empty temporary folder to fill;
    /// it replaces `path` at commit.
    pub fn folder(&mut self, path: &Path) -> Result<PathBuf> {
        self.check_new(path)?;
        let tmp = Temp::new(path, TEMP)?;
        std::fs::create_dir(&tmp.path).map_err(|e| Error::io(path, e))?;
        let inside = tmp.path.clone();
        self.staged.push((path.to_path_buf(), tmp));
        Ok(inside)
    }

    /// Name the output, not its temporary, in an error about a staged path.
    pub fn blame(&self, e: Error) -> Error {
        match e {
            Error::Io { path, cause } => {
                let target = self.staged.iter().find(|(_, t)| {
                    let name = t.path.file_name().map(|n| n.to_string_lossy().into_owned());
                    let p = path.file_name().map(|n| n.to_string_lossy().into_owned());
                    matches!((name, p), (Some(n), Some(p)) if p.contains(&n))
                });
                Error::io(target.map_or(path, |(p, _)| p.clone()), cause)
            }
            other => other,
        }
    }

    fn check_new(&self, path: &Path) -> Result<()> {
        if self.staged.iter().any(|(p, _)| p == path) {
            return Err(Error::Usage(format!(
                "{}: written twice by one command",
                path.display()
            )));
        }
        Ok(())
    }

    /// Put every staged output in place, or none.
    pub fn commit(mut self) -> Result<()> {
        let staged = std::mem::take(&mut self.staged);
        // 0. Never replace a folder by a file, or a folder that holds something.
        for (path, tmp) in &staged {
            if let Ok(old) = std::fs::symlink_metadata(path) {
                let new_is_dir = std::fs::metadata(&tmp.path).is_ok_and(|m| m.is_dir());
                let empty_dir =
                    old.is_dir() && std::fs::read_dir(path).is_ok_and(|mut d| d.next().is_none());
                if old.is_dir() && !(new_is_dir && empty_dir) {
                    return Err(Error::Usage(format!(
                        "{}: exists and is a folder{}; nothing was replaced",
                        path.display(),
                        if new_is_dir { " that is not empty" } else { "" }
                    )));
                }
            }
        }
        // 1. Move the previous outputs aside.
        let mut backups: Vec<(PathBuf, Temp)> = Vec::new();
        let restore = |backups: &mut Vec<(PathBuf, Temp)>| {
            for (path, b) in backups.drain(..).rev() {
                let _ = remove_any(&path);
                if std::fs::rename(&b.path, &path).is_ok() {
                    b.disarm();
                }
            }
        };
        for (path, _) in &staged {
            if std::fs::symlink_metadata(path).is_ok() {
                let b = match Temp::new(path, OLD) {
                    Ok(b) => b,
                    Err(e) => {
                        restore(&mut backups);
                        return Err(e);
                    }
                };
                if let Err(e) = std::fs::rename(path, &b.path) {
                    b.disarm();
                    restore(&mut backups);
                    return Err(Error::io(path, e));
                }
                // A backup must survive a signal: the next run restores it.
                b.keep_on_signal();
                backups.push((path.clone(), b));
            }
        }
        // 2. Rename the new ones into place.
        let mut placed: Vec<&PathBuf> = Vec::new();
        for (path, tmp) in &staged {
            if let Err(e) = std::fs::rename(&tmp.path, path) {
                for p in placed {
                    let _ = remove_any(p);
                }
                restore(&mut backups);
                return Err(Error::io(path, e));
            }
            placed.push(path);
        }
        for (_, tmp) in staged {
            tmp.disarm();
        }
        // 3. Only now drop the previous set.
        for (_, b) in backups {
            let _ = remove_any(&b.path);
            b.disarm();
        }
        Ok(())
    }
}

fn remove_any(p: &Path) -> std::io::Result<()> {
    match std::fs::symlink_metadata(p) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(p),
        Ok(_) => std::fs::remove_file(p),
        Err(e) => Err(e),
    }
}

// ---------------------------------------------------------------- temporaries

/// Marker of a temporary output.
const TEMP: &str = "tmp";
/// Marker of a previous output moved aside during a commit.
const OLD: &str = "old";

static SEQ: AtomicU64 = AtomicU64::new(0);
static LIVE: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());
static HANDLER: Once = Once::new();

/// A registered temporary path, removed on drop unless disarmed.
#[derive(Debug)]
struct Temp {
    path: PathBuf,
    armed: bool,
}

impl Temp {
    /// `dir/.NAME.<marker>-PID-SEQ` next to `target`; stale temporaries of
    /// `target` left by dead processes are removed first.
    fn new(target: &Path, marker: &str) -> Result<Temp> {
        install_handler();
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| {
                Error::Usage(format!("{}: an output needs a file name", target.display()))
            })?;
        remove_stale(target, &name);
        let seq = SEQ.fetch_add(1, Ordering::Relaxed);
        let path = target.with_file_name(format!(".{name}.{marker}-{}-{seq}", std::process::id()));
        lock_live().insert(path.clone());
        Ok(Temp { path, armed: true })
    }

    /// The path now belongs to someone else (renamed or restored).
    fn disarm(mut self) {
        lock_live().remove(&self.path);
        self.armed = false;
    }

    /// Not removed by the signal handler (still removed on drop).
    fn keep_on_signal(&self) {
        lock_live().remove(&self.path);
    }
}

impl Drop for Temp {
    fn drop(&mut self) {
        if self.armed {
            let _ = remove_any(&self.path);
            lock_live().remove(&self.path);
        }
    }
}

fn lock_live() -> std::sync::MutexGuard<'static, BTreeSet<PathBuf>> {
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Remove `.NAME.tmp-PID[-SEQ]` next to `target` whose process is gone;
/// restore `.NAME.old-PID-SEQ` when `target` itself is missing (a commit
/// was interrupted between moving the old file aside and putting the new
/// one in place), else remove it.
fn remove_stale(target: &Path, name: &str) {
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(file) = file.to_str() else { continue };
        let Some((marker, pid)) = parse_temp_name(file, name) else {
            continue;
        };
        if pid == std::process::id() || process_alive(pid) != Some(false) {
            continue;
        }
        let p = e.path();
        if marker == OLD && std::fs::symlink_metadata(target).is_err() {
            let _ = std::fs::rename(&p, target);
        } else {
            let _ = remove_any(&p);
        }
    }
}

/// `(marker, pid)` of `.NAME.<marker>-PID[-SEQ]`.
fn parse_temp_name<'a>(file: &'a str, name: &str) -> Option<(&'a str, u32)> {
    let rest = file
        .strip_prefix('.')?
        .strip_prefix(name)?
        .strip_prefix('.')?;
    let (marker, ids) = rest.split_once('-')?;
    if marker != TEMP && marker != OLD {
        return None;
    }
    let pid = ids.split('-').next()?;
    let seq_ok = ids
        .split('-')
        .skip(1)
        .all(|s| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()));
    if ids.split('-').count() > 2 || !seq_ok {
        return None;
    }
    Some((marker, pid.parse().ok()?))
}

/// Whether process `pid` exists; `None` where that cannot be told (no
/// `/proc`): then nothing is removed.
fn process_alive(pid: u32) -> Option<bool> {
    let proc_root = Path::new("/proc/self");
    if !proc_root.exists() {
        return None;
    }
    Some(Path::new(&format!("/proc/{pid}")).exists())
}

/// Install the process-wide SIGINT/SIGTERM handler once: it removes the
/// registered temporaries and exits with 128 + the signal number.
fn install_handler() {
    HANDLER.call_once(|| {
        #[cfg(unix)]
        {
            use signal_hook::consts::{SIGINT, SIGTERM};
            if let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM]) {
                let _ = std::thread::Builder::new()
                    .name("bodyport-signals".into())
                    .spawn(move || {
                        if let Some(sig) = signals.forever().next() {
                            cleanup_and_exit(128 + sig);
                        }
                    });
            }
        }
    });
}

/// Remove every registered temporary and exit, holding the registry lock
/// throughout: a thread that fails because its temporary vanished blocks
/// on the lock instead of exiting first with its own status.
fn cleanup_and_exit(code: i32) -> ! {
    let live = lock_live();
    for p in live.iter() {
        // A writer may still create one file inside a staged folder before
        // it blocks on the lock: retry until the folder is gone.
        for _ in 0..50 {
            if remove_any(p).is_ok() || std::fs::symlink_metadata(p).is_err() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }
    std::process::exit(code)
}

/// Remove every registered temporary (what the signal handler does).
pub fn cleanup_registered() {
    let live = std::mem::take(&mut *lock_live());
    for p in live {
        let _ = remove_any(&p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_parse_back_only_for_their_output() {
        assert_eq!(
            parse_temp_name(".a.glb.tmp-12-3", "a.glb"),
            Some(("tmp", 12))
        );
        assert_eq!(parse_temp_name(".a.glb.tmp-12", "a.glb"), Some(("tmp", 12)));
        assert_eq!(parse_temp_name(".a.glb.old-7-0", "a.glb"), Some(("old", 7)));
        assert_eq!(parse_temp_name(".a.glb.tmp-12-3", "b.glb"), None);
        assert_eq!(parse_temp_name(".a.glb.tmp-x", "a.glb"), None);
        assert_eq!(parse_temp_name(".a.glb.tmp-1-2-3", "a.glb"), None);
        assert_eq!(parse_temp_name("a.glb", "a.glb"), None);
    }

    #[test]
    fn every_write_gets_its_own_temporary_name() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("a.glb");
        let a = Temp::new(&out, TEMP).unwrap();
        let b = Temp::new(&out, TEMP).unwrap();
        assert_ne!(a.path, b.path);
    }
}
