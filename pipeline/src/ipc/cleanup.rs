//! Removing what killed processes leave of a domain (a root directory and a prefix).
//!
//! It matches the file layout of **iceoryx2 0.10** (the workspace's `iceoryx2 = "0.10"`); a
//! later version may name or mark its files differently, so check these facts against its
//! sources (`iceoryx2-cal`) before upgrading:
//!
//! - `<root>/nodes/`: one directory a node, its liveness a file lock. A node whose lock
//!   nobody holds is dead; [`cleanup_dead_nodes`] has iceoryx2 itself remove its resources
//!   (`DeadNodeView::try_remove_stale_resources`). Safe: the lock proves the owner gone.
//! - `<root>/services/<prefix><hash>.service`: a service's static config, written with mode
//!   0600 and made 0400 when complete (`static_storage/file.rs`: `INIT_PERMISSIONS`,
//!   `FINAL_PERMISSIONS`). One a SIGKILL left at 0600 makes every later open of the service
//!   fail with `HangsInCreation`. [`remove_services_hung_in_creation`] removes those older than
//!   a grace period. Safe: a live creator finishes in milliseconds, so a file still writable
//!   after the grace period has no creator left, and nothing can open the service as it is.
//! - `/dev/shm/<prefix><40 hex digits>[_.]…`: shared-memory segments, created with mode 0200
//!   and made 0600 once initialised (`dynamic_storage/posix_shared_memory.rs`). One left at
//!   0200 belongs to no node. [`remove_domain_leftovers`] removes those, and iceoryx2's
//!   per-domain management segment, only once no node of the domain is alive. Safe: nobody
//!   can be using them then, and the exact name pattern keeps a domain whose prefix extends
//!   this one out.

use super::{err, iceoryx_config};
use crate::config::IpcConfig;
use crate::port::PortError;
use iceoryx2::node::NodeState;
use iceoryx2::prelude::*;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::time::Duration;
use tracing::warn;

/// Where POSIX shared memory lives on Linux.
const SHM_DIR: &str = "/dev/shm";

/// Removes what dead nodes of this configuration left behind; returns how many were cleaned.
pub fn cleanup_dead_nodes(ipc: &IpcConfig) -> Result<usize, PortError> {
    let config = iceoryx_config(ipc)?;
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(d) = state {
            dead.push(d);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("nodes", "list", e))?;
    let mut cleaned = 0;
    for d in dead {
        if d.try_remove_stale_resources().is_ok() {
            cleaned += 1;
        }
    }
    Ok(cleaned)
}

/// Counts the nodes of this configuration that are still alive.
pub fn alive_nodes(ipc: &IpcConfig) -> Result<usize, PortError> {
    let config = iceoryx_config(ipc)?;
    let mut alive = 0;
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("nodes", "list", e))?;
    Ok(alive)
}

/// Removes the static configs of the domain's services that hang in creation (see the module
/// doc): files still writable (unfinished) for longer than `older_than`. Returns how many
/// were removed.
pub fn remove_services_hung_in_creation(ipc: &IpcConfig, older_than: Duration) -> usize {
    let dir = Path::new(&ipc.root).join("services");
    let removed = remove_files_where(&dir, |name, meta| {
        let ours = name.starts_with(ipc.prefix.as_str()) && name.ends_with(".service");
        let unfinished = meta.permissions().mode() & 0o200 != 0;
        let old = meta
            .modified()
            .ok()
            .and_then(|m| m.elapsed().ok())
            .is_some_and(|age| age > older_than);
        ours && unfinished && old
    });
    for name in &removed {
        warn!("removed {name}: a service left unfinished by a killed process");
    }
    removed.len()
}

/// After a run: when no node of this configuration is alive any more, removes the dead
/// nodes' leftovers, iceoryx2's per-domain management segment (the one file iceoryx2 keeps in
/// `/dev/shm` after every process has gone) and the segments a killed process left
/// unfinished, so nothing of the run stays behind. Returns whether the domain is now clean.
pub fn remove_domain_leftovers(ipc: &IpcConfig) -> Result<bool, PortError> {
    cleanup_dead_nodes(ipc)?;
    if alive_nodes(ipc)? > 0 {
        return Ok(false);
    }
    let config = iceoryx_config(ipc)?;
    #[allow(unsafe_code)]
    // SAFETY: iceoryx2 requires that no process uses the domain (root + prefix) while its
    // management segment is removed; we checked that no node of the domain is alive. A
    // domain is one pipeline's own (the config's prefix), so no unrelated user shares it.
    let removed = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) };
    removed.map_err(|e| err("domain", "remove management segment", e))?;
    let unfinished = remove_unfinished_segments(Path::new(SHM_DIR), &ipc.prefix);
    if unfinished > 0 {
        warn!("removed {unfinished} shared-memory segment(s) left unfinished by a killed process");
    }
    Ok(true)
}

/// Removes the domain's segments in `dir` whose creation a killed process did not finish
/// (mode 0200, see the module doc). Only names of the form `<prefix><40 hex digits>[_.]…`
/// count, so a domain whose prefix extends this one is never touched. Call it only when no
/// node of the domain is alive. Returns how many were removed.
fn remove_unfinished_segments(dir: &Path, prefix: &str) -> usize {
    let ours = |name: &str| {
        name.strip_prefix(prefix).is_some_and(|rest| {
            let b = rest.as_bytes();
            b.len() > 40
                && b[..40].iter().all(u8::is_ascii_hexdigit)
                && matches!(b[40], b'_' | b'.')
        })
    };
    remove_files_where(dir, |name, meta| {
        ours(name) && meta.permissions().mode() & 0o777 == 0o200
    })
    .len()
}

/// Removes the files directly in `dir` for which `doomed(name, metadata)` holds; returns the
/// names removed (none when `dir` cannot be read).
fn remove_files_where(
    dir: &Path,
    doomed: impl Fn(&str, &std::fs::Metadata) -> bool,
) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for e in entries.filter_map(|e| e.ok()) {
        let name = e.file_name().to_string_lossy().into_owned();
        let Ok(meta) = e.metadata() else { continue };
        if doomed(&name, &meta) && std::fs::remove_file(e.path()).is_ok() {
            removed.push(name);
        }
    }
    removed
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn make(dir: &Path, name: &str, mode: u32) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, b"x").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        p
    }

    #[test]
    fn only_the_domains_unfinished_segments_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let hash = "33c1ac61b54bf6edd0a0a8390f0c2fd7cf74d745";
        let unfinished = make(dir.path(), &format!("dom_{hash}_1.event_mgmt"), 0o200);
        let finished = make(dir.path(), &format!("dom_{hash}_2.event_mgmt"), 0o600);
        let other_domain = make(dir.path(), &format!("dom_x_{hash}_3.event_mgmt"), 0o200);
        let not_a_segment = make(dir.path(), "dom_notes", 0o200);
        assert_eq!(remove_unfinished_segments(dir.path(), "dom_"), 1);
        assert!(!unfinished.exists());
        assert!(finished.exists() && other_domain.exists() && not_a_segment.exists());
    }

    #[test]
    fn a_missing_directory_removes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(
            remove_unfinished_segments(&dir.path().join("missing"), "dom_"),
            0
        );
    }

    #[test]
    fn iceoryx2s_global_configuration_points_at_an_empty_root_of_the_pipelines_own() {
        // iceoryx2 falls back to its global configuration to clean up a dead node whose details
        // it cannot read: set from ours, it searches for no config file (and warns of none),
        // and its root is a directory of the pipeline's where nothing lives.
        let (root, ipc, _) = domain();
        iceoryx_config(&ipc).unwrap();
        let global = Config::global_config();
        let fallback = format!("{}/{}/", root.path().display(), super::super::FALLBACK_DIR);
        assert_eq!(
            String::from_utf8_lossy(global.global.root_path().as_bytes()),
            fallback
        );
    }

    /// A domain `dom_` under a temp root, and its services directory.
    fn domain() -> (tempfile::TempDir, IpcConfig, std::path::PathBuf) {
        let root = tempfile::tempdir().unwrap();
        let services = root.path().join("services");
        std::fs::create_dir(&services).unwrap();
        let ipc = IpcConfig {
            root: root.path().to_path_buf(),
            prefix: "dom_".into(),
            ..IpcConfig::default()
        };
        (root, ipc, services)
    }

    #[test]
    fn only_the_domains_old_unfinished_service_files_are_removed() {
        let (_root, ipc, services) = domain();
        let hour_ago = std::time::SystemTime::now() - Duration::from_secs(3600);
        let hung = make(&services, "dom_abc.service", 0o600);
        let done = make(&services, "dom_def.service", 0o400);
        let other = make(&services, "other_abc.service", 0o600);
        for p in [&hung, &done, &other] {
            let f = std::fs::File::options().write(true).open(p);
            // Read-only files are opened read-only to set their times.
            let f = f.or_else(|_| std::fs::File::open(p)).unwrap();
            f.set_modified(hour_ago).unwrap();
        }
        assert_eq!(
            remove_services_hung_in_creation(&ipc, Duration::from_secs(60)),
            1
        );
        assert!(!hung.exists());
        assert!(done.exists() && other.exists());
    }

    #[test]
    fn a_service_file_within_the_grace_period_is_kept() {
        let (_root, ipc, services) = domain();
        let fresh = make(&services, "dom_abc.service", 0o600);
        assert_eq!(
            remove_services_hung_in_creation(&ipc, Duration::from_secs(3600)),
            0
        );
        assert!(fresh.exists());
    }
}
