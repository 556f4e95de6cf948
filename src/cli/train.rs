//! `ria train`: settings from an optional JSON config file, overridden by flags.

use crate::error::{Error, Result};
use crate::train::config::TrainConfig;
use crate::train::{train, Outcome};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Ctrl-C (SIGINT) and SIGTERM set this flag; the training loop saves and returns.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    // A second handler cannot be installed; a process trains once, so ignore that case.
    let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
    flag
}

/// Reads a JSON config file (every field optional; unknown fields are an error).
pub fn read_config(path: &Path) -> Result<TrainConfig> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| Error::new(format!("{}: {e}", path.display())))
}

/// Trains with `cfg`, or continues the run in `resume` (its own settings, with
/// `more_epochs` raising its epoch count when given).
pub fn run(cfg: TrainConfig, resume: Option<PathBuf>, more_epochs: Option<usize>) -> Result<()> {
    let stop = stop_flag();
    let (cfg, resuming) = match resume {
        Some(dir) => {
            let mut saved = crate::train::load_run_config(&dir)?;
            if let Some(e) = more_epochs {
                saved.epochs = e;
            }
            (saved, true)
        }
        None => (cfg, false),
    };
    let out = cfg.out.clone();
    match train(cfg, resuming, &stop, &mut std::io::stderr())? {
        Outcome::Finished => {
            println!("trained: {}", out.join("model.safetensors").display());
            Ok(())
        }
        Outcome::Interrupted { .. } => {
            Err(Error::new(format!("interrupted; continue with: ria train --resume {}", out.display())))
        }
    }
}
