//! One writer per run folder: an exclusive advisory lock (`flock`) on `RUN/.lock`, held
//! for the whole run by the process that writes the folder (a training run, rank 0 of a
//! data-parallel one). The operating system releases it when the process ends, however
//! it ends, so a killed run never leaves a stale lock; a second writer is refused at
//! once, naming the process and host that hold the folder. Readers (`ria eval`,
//! `inspect`, `explain`, `audit`) take no lock: every file they read is renamed into
//! place whole (src/io.rs).

use crate::error::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// The lock file's name inside a run folder.
pub const LOCK_FILE: &str = ".lock";

/// A held lock on a run folder; released when dropped (the file is closed).
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    dir: PathBuf,
    /// The folder did not exist before the lock made it.
    created: bool,
}

impl FolderLock {
    /// Locks `dir` (made if it does not exist) for this process, or refuses: the folder
    /// is another process's while it runs.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        let created = !dir.exists();
        std::fs::create_dir_all(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))?;
        let path = dir.join(LOCK_FILE);
        let named = |e: std::io::Error| Error::new(format!("{}: {e}", path.display()));
        let unwritable = |e: &dyn std::fmt::Display| {
            Error::new(format!(
                "{}: the run folder cannot be written ({e}); nothing was read or written",
                dir.display()
            ))
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| unwritable(&format!("{}: {e}", path.display())))?;
        // SAFETY: flock on a file descriptor this process owns; no memory is touched.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let who = if holder.is_empty() { "another process".to_string() } else { holder.to_string() };
                return Err(Error::new(format!(
                    "{} is in use by {who}: one run writes a folder at a time; wait for it to end or stop it",
                    dir.display()
                )));
            }
            return Err(named(err));
        }
        file.set_len(0).and_then(|_| file.seek(SeekFrom::Start(0))).map_err(named)?;
        write!(file, "ria (pid {} on host {})", std::process::id(), hostname()).map_err(named)?;
        file.flush().map_err(named)?;
        let lock = FolderLock { _file: file, dir: dir.to_path_buf(), created };
        // The lock file of an earlier run can stay writable in a folder that is not
        // (chmod a-w), and every file a run writes is a new one renamed into place: so
        // the folder itself must take a new file, checked now, before anything is read.
        if let Err(e) = probe_writable(dir) {
            lock.undo();
            return Err(unwritable(&e));
        }
        Ok(lock)
    }

    /// For a run refused after the lock: the folder as it was when nothing else was
    /// written there: the lock file removed, and the folder too if the lock made it
    /// (nothing a refused run made is left behind).
    pub fn undo(self) {
        let lock = self.dir.join(LOCK_FILE);
        let only_lock = std::fs::read_dir(&self.dir)
            .map(|entries| entries.flatten().all(|e| e.file_name() == LOCK_FILE))
            .unwrap_or(false);
        if only_lock {
            let _ = std::fs::remove_file(&lock);
            if self.created {
                let _ = std::fs::remove_dir(&self.dir);
            }
        }
    }
}

/// Makes and removes a new file in `dir`, as an atomic write would.
fn probe_writable(dir: &Path) -> std::io::Result<()> {
    let probe = dir.join(format!(".write-probe-{}", std::process::id()));
    OpenOptions::new().write(true).create_new(true).open(&probe)?;
    std::fs::remove_file(&probe)
}

/// This machine's host name (or "unknown").
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "unknown".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A second lock on a held folder is refused naming the holder (flock locks belong
    /// to the open file, so a second open in one process conflicts as another process
    /// would); once the first is dropped the folder can be locked again.
    #[test]
    fn a_held_folder_refuses_a_second_writer_until_released() {
        let dir = std::env::temp_dir().join(format!("ria-lock-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let first = FolderLock::acquire(&dir).unwrap();
        let err = FolderLock::acquire(&dir).unwrap_err().message().to_string();
        assert!(err.contains("is in use by ria (pid") && err.contains(&std::process::id().to_string()), "{err}");
        drop(first);
        let again = FolderLock::acquire(&dir).unwrap();
        again.undo();
        assert!(
            dir.is_dir() && !dir.join(LOCK_FILE).exists(),
            "undo keeps a folder the lock did not make, without the lock file"
        );
        std::fs::remove_dir_all(&dir).unwrap();
        FolderLock::acquire(&dir).unwrap().undo();
        assert!(!dir.exists(), "a lock that made the folder and wrote nothing else leaves nothing");
    }
}
