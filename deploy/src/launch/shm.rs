//! Shared-memory hygiene of a run: its own iceoryx2 prefix, its files readable by its user only,
//! and nothing of it left on disk once it ends.

use anyhow::{Context, Result};
use std::path::PathBuf;

/// A per-run iceoryx2 prefix: unique across concurrent runs on the host.
pub fn unique_prefix() -> String {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    format!("arcrl{}x{:x}_", std::process::id(), nanos % 0xffff_ffff)
}

pub use arcrl_shared::ipc::leftover_files;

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

/// The process id in a prefix made by [`unique_prefix`] (`arcrl<pid>x<hex>_…`), if it is one.
fn prefix_pid(file_name: &str) -> Option<i32> {
    let rest = file_name.strip_prefix("arcrl")?;
    let (pid, rest) = rest.split_once('x')?;
    let (stamp, _) = rest.split_once('_')?;
    let hex = !stamp.is_empty() && stamp.chars().all(|c| c.is_ascii_hexdigit());
    let digits = !pid.is_empty() && pid.chars().all(|c| c.is_ascii_digit());
    (hex && digits).then(|| pid.parse().ok()).flatten()
}

/// Whether a process of this id exists (any user's: a live stranger's files are not ours to judge).
fn process_exists(pid: i32) -> bool {
    // SAFETY: signal 0 only checks that the process exists; nothing is sent.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// Removes the shared-memory and iceoryx2 files of `arcrl up` runs of this user whose supervisor
/// is gone (killed with SIGKILL, so it never cleaned up: iceoryx2 keeps a dead run's node-counter
/// segment in `/dev/shm` for good). A supervisor's children die with it (parent-death signal), so
/// a run whose supervisor is gone has no process left that could use them. Returns the files removed.
pub fn remove_dead_runs() -> Vec<PathBuf> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let mut removed = Vec::new();
    let dirs =
        ["/dev/shm", "/tmp/iceoryx2", "/tmp/iceoryx2/services", "/tmp/iceoryx2/nodes", "/tmp/iceoryx2/tmp"];
    for dir in dirs {
        let Ok(rd) = std::fs::read_dir(dir) else { continue };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let Some(pid) = prefix_pid(&name) else { continue };
            let ours = e.metadata().is_ok_and(|m| m.uid() == me && m.is_file());
            if ours && !process_exists(pid) && std::fs::remove_file(e.path()).is_ok() {
                removed.push(e.path());
            }
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_of_arcrl_up_runs_are_recognised() {
        assert_eq!(prefix_pid("arcrl16143xacf86037_0354a2_1584.data"), Some(16143));
        assert_eq!(prefix_pid(&format!("{}abc.event", unique_prefix())), Some(std::process::id() as i32));
        for other in
            ["arcrlbench12_x.data", "test12_mpc_x", "arcrl12x_", "arcrlx1f_", "arcrl12xzz_a", "iox2_x"]
        {
            assert_eq!(prefix_pid(other), None, "{other}");
        }
    }

    #[test]
    fn the_files_of_dead_runs_go_and_those_of_live_runs_stay() {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let dead_file = PathBuf::from(format!("/dev/shm/arcrl{dead}x5eed_test_node_counter"));
        let live_file = PathBuf::from(format!("/dev/shm/arcrl{}x5eed_test_node_counter", std::process::id()));
        std::fs::write(&dead_file, b"left by a SIGKILLed run").unwrap();
        std::fs::write(&live_file, b"in use").unwrap();
        let removed = remove_dead_runs();
        let live_kept = live_file.exists();
        let _ = std::fs::remove_file(&live_file);
        assert!(removed.contains(&dead_file) && !dead_file.exists(), "{removed:?}");
        assert!(live_kept, "a live run's file was removed");
    }
}
