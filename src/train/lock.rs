//! One writer per run folder: an exclusive advisory lock (`flock`) on `RUN/.lock`, held
//! for the whole run by the process that writes the folder (a training run, rank 0 of a
//! data-parallel one). The operating system releases it when the process ends, however
//! it ends, so a killed run never leaves a stale lock; a second writer is refused at
//! once, naming the process and host that hold the folder. Readers (`ria eval`,
//! `inspect`, `explain`, `audit`) take no lock: every file they read is renamed into
//! place whole (src/io.rs).
//!
//! A `flock` belongs to the open file, and a process started by another thread holds a
//! copy of every descriptor from its fork to its exec (which closes them). A lock this
//! process dropped can so stay held for that moment, and the file then still names
//! this process. The folders this process holds are listed (`HELD`): a folder it does
//! not hold but whose lock names it is waited for (up to `RELEASE_WAIT`), and one it
//! holds is refused at once, as another process's is.

use crate::error::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The lock file's name inside a run folder.
pub const LOCK_FILE: &str = ".lock";

/// The folders this process holds locked, by canonical path.
static HELD: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// How long a lock that names this process, on a folder this process does not hold, is
/// waited for: a child between fork and exec holds it, and a loaded machine can leave
/// that child unscheduled for a while.
const RELEASE_WAIT: Duration = Duration::from_secs(10);

/// A held lock on a run folder; released when dropped (the file is closed).
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    dir: PathBuf,
    /// `dir`'s canonical path, as listed in `HELD`.
    canonical: PathBuf,
    /// The folders this lock made, deepest first (`dir` and any missing parents): a
    /// refused run removes them again.
    created: Vec<PathBuf>,
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let mut held = HELD.lock().unwrap_or_else(|p| p.into_inner());
        held.retain(|d| *d != self.canonical);
    }
}

/// The lock file's text: who holds the folder.
fn holder_text() -> String {
    format!("ria (pid {} on host {})", std::process::id(), hostname())
}

fn in_use(dir: &Path, holder: &str) -> Error {
    let who = if holder.is_empty() { "another process" } else { holder };
    Error::new(format!(
        "{} is in use by {who}: one run writes a folder at a time; wait for it to end or stop it",
        dir.display()
    ))
}

impl FolderLock {
    /// Locks `dir` (made if it does not exist) for this process, or refuses: the folder
    /// is another process's while it runs.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        let created: Vec<PathBuf> =
            dir.ancestors().take_while(|a| !a.as_os_str().is_empty() && !a.exists()).map(Path::to_path_buf).collect();
        std::fs::create_dir_all(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))?;
        let path = dir.join(LOCK_FILE);
        let named = |e: std::io::Error| Error::new(format!("{}: {e}", path.display()));
        let unwritable = |e: &dyn std::fmt::Display| {
            Error::new(format!(
                "{}: the run folder cannot be written ({e}); nothing was read or written",
                dir.display()
            ))
        };
        let canonical = dir.canonicalize().map_err(|e| Error::new(format!("{}: {e}", dir.display())))?;
        // Held from the check to the listing, so two threads cannot both take the folder.
        let mut held = HELD.lock().unwrap_or_else(|p| p.into_inner());
        if held.contains(&canonical) {
            return Err(in_use(dir, &holder_text()));
        }
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| unwritable(&format!("{}: {e}", path.display())))?;
        let deadline = Instant::now() + RELEASE_WAIT;
        // SAFETY: flock on a file descriptor this process owns; no memory is touched.
        while unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(named(err));
            }
            let mut holder = String::new();
            let _ = file.seek(SeekFrom::Start(0)).and_then(|_| file.read_to_string(&mut holder));
            let holder = holder.trim();
            // Not this process's (it holds none of its own that `HELD` does not list):
            // another writer, refused at once.
            if holder != holder_text() || Instant::now() >= deadline {
                return Err(in_use(dir, holder));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        file.set_len(0).and_then(|_| file.seek(SeekFrom::Start(0))).map_err(named)?;
        write!(file, "{}", holder_text()).map_err(named)?;
        file.flush().map_err(named)?;
        held.push(canonical.clone());
        drop(held);
        let lock = FolderLock { _file: file, dir: dir.to_path_buf(), canonical, created };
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
            // Deepest first; a folder something else was put in meanwhile stays.
            for d in &self.created {
                if std::fs::remove_dir(d).is_err() {
                    break;
                }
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

    /// A process started by another thread inherits the lock file's descriptor until it
    /// execs: a lock dropped in that moment is still held by the child for a while. The
    /// folder must then be taken again, not refused as another writer's.
    #[test]
    fn a_released_folder_is_taken_again_while_another_thread_starts_processes() {
        let dir = std::env::temp_dir().join(format!("ria-lock-spawn-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let spawner = {
            let done = done.clone();
            std::thread::spawn(move || {
                let mut started = 0;
                while !done.load(std::sync::atomic::Ordering::Relaxed) {
                    std::process::Command::new("true").status().unwrap();
                    started += 1;
                }
                started
            })
        };
        let mut refused = Vec::new();
        for _ in 0..400 {
            match FolderLock::acquire(&dir) {
                Ok(lock) => drop(lock),
                Err(e) => refused.push(e.message().to_string()),
            }
        }
        done.store(true, std::sync::atomic::Ordering::Relaxed);
        let started = spawner.join().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(started > 10, "the other thread started only {started} processes");
        assert!(
            refused.is_empty(),
            "{} of 400 refused, while {started} processes started: {:?}",
            refused.len(),
            refused.first()
        );
    }
}
