//! File I/O rules: atomic writes (never a half-written output file) and bounded reads (never an unbounded
//! allocation from an input path). Every temporary file that exists is also listed process-wide, so that an
//! interrupted program can remove them ([`remove_temporary_files`], called by the CLI's Ctrl-C handler).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Temporary files of this process that exist now (created, not yet renamed or removed).
static TEMPORARIES: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

fn temporaries() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    TEMPORARIES.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn forget_temporary(tmp: &Path) {
    temporaries().retain(|p| p != tmp);
}

/// Removes every temporary file this process has staged and not yet renamed into place; returns how many. For an
/// interrupt handler (the process is about to exit): the targets stay untouched, so an interrupted command leaves
/// neither a partial output nor a `.NAME.tmp-PID-N` file behind.
///
/// The list stays locked afterwards, for good: a thread that is about to create a temporary file or to rename a
/// batch into place waits (creating a file and listing it, and renaming a whole batch, each happen under the lock),
/// so no temporary file can appear after the removal and no batch can be half renamed. Call it only right before
/// the process exits.
pub fn remove_temporary_files() -> usize {
    let mut list = temporaries();
    let n = list.len();
    for p in list.drain(..) {
        let _ = std::fs::remove_file(p);
    }
    std::mem::forget(list);
    n
}

/// Number of files renamed into place by this process so far (an interrupt handler reports whether outputs
/// were already complete).
pub fn committed_files() -> usize {
    COMMITTED.load(Ordering::SeqCst)
}

static COMMITTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Writes `bytes` to `path` atomically: a temporary file `.NAME.tmp-PID-N` in the same folder (unique per process
/// and call, so concurrent writers never share one), flushed to disk, then renamed into place. On error the
/// temporary file is removed and `path` is left untouched. See [`AtomicBatch`] for the rules on existing targets.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut batch = AtomicBatch::new();
    batch.stage(path, bytes)?;
    batch.commit()
}

/// All-or-nothing output of several files: each [`stage`](Self::stage) writes one file's temporary copy (so memory
/// holds one file at a time), and [`commit`](Self::commit) renames them all into place only after every one was
/// written; if anything fails first, or the batch is dropped without commit (an early `?` return), the temporary
/// files are removed and no target is touched.
///
/// Targets: a missing path or a regular file is (re)placed; a symbolic link is followed and its target replaced (the
/// link stays); anything else that exists (a device such as `/dev/full`, a FIFO, a socket, a folder) is refused,
/// never replaced by a regular file. The same path staged twice is refused.
#[derive(Debug, Default)]
pub struct AtomicBatch {
    /// (temporary file, final path) of each staged file.
    staged: Vec<(PathBuf, PathBuf)>,
    /// Files written incrementally ([`stage_stream`](Self::stage_stream)): index into `staged` and the open file.
    streams: Vec<(usize, std::io::BufWriter<std::fs::File>)>,
}

/// A file of an [`AtomicBatch`] that is written piece by piece ([`AtomicBatch::append`]), so an output larger than
/// memory never has to be held whole.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamId(usize);

impl AtomicBatch {
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes `bytes` to a temporary file beside `path` (fsync'ed); `path` itself is untouched until `commit`.
    pub fn stage(&mut self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
        let target = output_target(path)?;
        if self.staged.iter().any(|(_, t)| *t == target) {
            return Err(invalid(format!("is written twice by one command ({})", target.display())));
        }
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target.file_name().ok_or_else(|| invalid("has no file name".into()))?;
        let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{}.tmp-{}-{n}", name.to_string_lossy(), std::process::id()));
        // listed and created under the lock: an interrupt handler removes it, or it does not exist yet and is
        // never created (the handler keeps the lock until the process exits)
        let created = {
            let mut list = temporaries();
            list.push(tmp.clone());
            std::fs::File::create(&tmp)
        };
        let result = created.and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        });
        match result {
            Ok(()) => {
                self.staged.push((tmp, target));
                Ok(())
            }
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                forget_temporary(&tmp);
                Err(e)
            }
        }
    }

    /// Opens a temporary file beside `path` to be written incrementally with [`append`](Self::append); like
    /// [`stage`](Self::stage), `path` is untouched until `commit`, and a dropped batch removes it.
    pub fn stage_stream(&mut self, path: &Path) -> std::io::Result<StreamId> {
        self.stage(path, &[])?;
        let index = self.staged.len() - 1;
        let f = std::fs::OpenOptions::new().append(true).open(&self.staged[index].0)?;
        self.streams.push((index, std::io::BufWriter::with_capacity(1 << 20, f)));
        Ok(StreamId(self.streams.len() - 1))
    }

    /// Appends `bytes` to a streamed file.
    pub fn append(&mut self, id: StreamId, bytes: &[u8]) -> std::io::Result<()> {
        self.streams[id.0].1.write_all(bytes)
    }

    /// Renames every staged file into place (renames within a folder; they fail only if the folder itself goes
    /// away meanwhile, and then the remaining temporary files are removed). Streamed files are flushed and
    /// fsync'ed first; a write error there fails the commit before anything is renamed.
    pub fn commit(mut self) -> std::io::Result<()> {
        for (_, w) in std::mem::take(&mut self.streams) {
            let f = w.into_inner().map_err(|e| e.into_error())?;
            f.sync_all()?;
        }
        let staged = std::mem::take(&mut self.staged);
        let mut result = Ok(());
        // the whole batch is renamed under the lock of the temporaries list: an interrupt handler runs before
        // (and removes every temporary file) or after (every file is in place), never in between
        let mut list = temporaries();
        for (tmp, target) in &staged {
            if result.is_ok() {
                result = std::fs::rename(tmp, target);
                if result.is_ok() {
                    COMMITTED.fetch_add(1, Ordering::SeqCst);
                }
            }
            if result.is_err() {
                let _ = std::fs::remove_file(tmp);
            }
            list.retain(|p| p != tmp);
        }
        result
    }
}

impl Drop for AtomicBatch {
    fn drop(&mut self) {
        self.streams.clear();
        for (tmp, _) in self.staged.drain(..) {
            let _ = std::fs::remove_file(&tmp);
            forget_temporary(&tmp);
        }
    }
}

fn invalid(msg: String) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::InvalidInput, msg)
}

/// What a path that is not a regular file is, for messages.
fn not_regular(meta: &std::fs::Metadata) -> &'static str {
    if meta.is_dir() { "a folder" } else { "not a regular file (a device, FIFO or socket)" }
}

/// The file an output path writes: itself, or a symbolic link's target; refuses existing non-regular files.
fn output_target(path: &Path) -> std::io::Result<PathBuf> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(path.to_path_buf()),
        Err(e) => Err(e),
        Ok(m) if m.file_type().is_symlink() => {
            let target = std::fs::canonicalize(path).map_err(|e| invalid(format!("is a symbolic link that cannot be followed ({e})")))?;
            output_target(&target)
        }
        Ok(m) if m.is_file() => Ok(path.to_path_buf()),
        Ok(m) => Err(invalid(format!("exists and is {}; refusing to replace it", not_regular(&m)))),
    }
}

/// True when `a` and `b` name the same existing file (through links or different spellings): an output that is
/// also an input would be overwritten while it is the command's source.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// Reads a whole input file of at most `limit` bytes. Refuses, before reading anything, what is not a regular
/// file (a device such as `/dev/zero`, a FIFO, a folder) and files whose size exceeds the limit, so a bad path can
/// never make the reader allocate without bound. The error's message says which rule failed; the caller adds the
/// path.
pub fn read_input(path: &Path, limit: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    // a FIFO without a writer would block a plain open forever: look before opening (and, on Unix, open without
    // blocking, so one swapped in meanwhile cannot block either; the check below refuses it)
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(invalid(format!("is {}", not_regular(&meta))));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let file = options.open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(invalid(format!("is {}", not_regular(&meta))));
    }
    if meta.len() > limit {
        return Err(invalid(format!("is {} bytes, more than the limit of {limit} bytes for this kind of file", meta.len())));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(invalid(format!("grew past the limit of {limit} bytes while being read")));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("modi-io-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    #[test]
    fn batch_is_all_or_nothing() {
        let dir = scratch("batch");
        // a failure while staging the second file leaves neither file nor any temporary file
        let mut b = AtomicBatch::new();
        b.stage(&dir.join("a.npy"), b"aaa").unwrap();
        let e = b.stage(&dir.join("no/such/folder/b.npy"), b"bbb");
        assert!(e.is_err());
        drop(b);
        assert_eq!(names(&dir), Vec::<String>::new());
        // the same path twice is refused
        let mut b = AtomicBatch::new();
        b.stage(&dir.join("a.npy"), b"1").unwrap();
        assert!(b.stage(&dir.join("a.npy"), b"2").unwrap_err().to_string().contains("twice"));
        b.commit().unwrap();
        assert_eq!(names(&dir), ["a.npy"]);
        assert_eq!(std::fs::read(dir.join("a.npy")).unwrap(), b"1");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn special_targets_are_refused_and_links_followed() {
        let dir = scratch("special");
        let e = write_atomic(Path::new("/dev/null"), b"x").unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
        std::fs::create_dir(dir.join("d")).unwrap();
        assert!(write_atomic(&dir.join("d"), b"x").unwrap_err().to_string().contains("folder"));
        std::fs::write(dir.join("real.bin"), b"old").unwrap();
        std::os::unix::fs::symlink(dir.join("real.bin"), dir.join("link.bin")).unwrap();
        write_atomic(&dir.join("link.bin"), b"new").unwrap();
        assert!(std::fs::symlink_metadata(dir.join("link.bin")).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(dir.join("real.bin")).unwrap(), b"new");
        assert!(same_file(&dir.join("link.bin"), &dir.join("real.bin")));
        assert!(!same_file(&dir.join("real.bin"), &dir.join("missing.bin")));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn read_input_refuses_devices_folders_and_oversized_files() {
        let dir = scratch("read");
        let f = dir.join("ten.bin");
        std::fs::write(&f, [7u8; 10]).unwrap();
        assert_eq!(read_input(&f, 10).unwrap(), vec![7u8; 10]);
        let e = read_input(&f, 9).unwrap_err().to_string();
        assert!(e.contains("10 bytes, more than the limit of 9"), "{e}");
        let e = read_input(&dir, 100).unwrap_err().to_string();
        assert!(e.contains("folder"), "{e}");
        #[cfg(unix)]
        {
            let e = read_input(Path::new("/dev/zero"), 1 << 40).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
            // a FIFO without a writer: refused at once (a plain open would block forever)
            let fifo = dir.join("pipe");
            assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
            let e = read_input(&fifo, 100).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
