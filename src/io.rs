//! Writing files so that nothing a user made is ever half-written.

use crate::error::{Error, Result};
use std::fs::{self, File};
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed to
/// disk, then renamed over the target. A crash at any moment leaves either the old file
/// or the new one, never a torn one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| Error::new(format!("{}: not a file path", path.display())))?;
    let tmp = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let fail = |e: std::io::Error| Error::new(format!("writing {}: {e}", path.display()));
    let result = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)?;
        // Make the rename itself durable.
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map_err(fail)
}

/// Whether [`write_atomic`] could write `path`: its folder exists and a file can be
/// created in it (the temporary file it would write, created and removed at once).
pub fn check_writable(path: &Path) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(Error::new(format!(
            "{}: the folder {} does not exist (create it first)",
            path.display(),
            dir.display()
        )));
    }
    let name = path.file_name().ok_or_else(|| Error::new(format!("{}: not a file path", path.display())))?;
    let probe = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    File::create(&probe).map_err(|e| Error::new(format!("{}: cannot be written ({e})", path.display())))?;
    fs::remove_file(&probe).map_err(|e| Error::new(format!("{}: {e}", probe.display())))
}

/// Writes a value as pretty-printed JSON, atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    write_atomic(path, text.as_bytes())
}
