//! Shared-memory hygiene of a run: its own iceoryx2 prefix, its files readable by its user only,
//! and nothing of it left on disk once it ends.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// A per-run iceoryx2 prefix: unique across concurrent runs on the host.
pub fn unique_prefix() -> String {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    format!("arcrl{}x{:x}_", std::process::id(), nanos % 0xffff_ffff)
}

/// Files of the run's iceoryx2 prefix still on disk (shared memory and iceoryx2's own state).
pub fn leftover_files(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut scan = |dir: &Path| {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if name.starts_with(prefix) {
                    out.push(e.path());
                }
            }
        }
    };
    scan(Path::new("/dev/shm"));
    for sub in ["", "services", "nodes", "tmp"] {
        scan(&Path::new("/tmp/iceoryx2").join(sub));
    }
    out
}

/// Makes every file of the run's prefix owner-only. iceoryx2 creates its node-counter segment
/// (`<prefix>…global_mgmt`) readable and writable by everyone (`enable_global_access(true)`, so
/// that several users can share a domain); a run's domain is its own, and `arcrl up` creates
/// that segment before any other process of the run exists, so narrowing it here covers the run.
/// Everything else iceoryx2 creates is already owner-only.
pub fn restrict_to_user(prefix: &str) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    for f in leftover_files(prefix) {
        let meta = std::fs::metadata(&f).with_context(|| format!("reading {}", f.display()))?;
        let mode = meta.permissions().mode();
        if mode & 0o077 != 0 {
            std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode & 0o700))
                .with_context(|| format!("making {} owner-only", f.display()))?;
        }
    }
    Ok(())
}

/// Removes whatever still carries the run's prefix. iceoryx2 keeps its node-registry segment
/// after the last node; call this only once every process of the run is gone.
pub fn remove_leftovers(prefix: &str) {
    for f in leftover_files(prefix) {
        let _ = std::fs::remove_file(&f);
    }
}
