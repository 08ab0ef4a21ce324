//! The directories iceoryx2 keeps its files in, checked before a node is created.
//!
//! iceoryx2 keeps node details, monitor tokens and static service files below its root
//! directory (`/tmp/iceoryx2` by default: `services/`, `nodes/`), and its shared-memory segments
//! in `/dev/shm`. Segments and files are owner-only, but a directory decides who may *delete* what
//! is in it: when another user created the root (say `0777` before any mimic process ran), that
//! user cannot read this system's files but can remove them, and a process restarted afterwards
//! never finds its peers again. So every directory on the way (each ancestor too, and the target
//! of a symbolic link) must belong to this user or to root, and must not be writable by group or
//! others unless it has the sticky bit (which stops them from deleting files they do not own,
//! the way `/tmp` and `/dev/shm` are made). Otherwise [`super::create_node`] refuses to start,
//! naming the directory, its owner and mode, and the fix.
//!
//! A failed node creation can leave its details file behind: iceoryx2 writes
//! `nodes/<id>/iox2_node.details` before it creates the node's monitor token and does not remove
//! it when the token fails, and nothing lists a node without a token, so nothing would ever
//! remove it. [`remove_failed_node_details`] removes exactly what such an attempt left.

use super::IpcError;
use iceoryx2::config::Config;
use std::collections::BTreeSet;
use std::ffi::OsString;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// What makes a directory unsafe for iceoryx2's files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DirectoryProblem {
    /// Neither this user nor root owns it: its owner can delete or replace what is in it.
    OtherOwner,
    /// Group or others may write to it and it has no sticky bit: they can delete what is in it.
    WritableByOthers,
}

impl DirectoryProblem {
    fn explain(self) -> &'static str {
        match self {
            DirectoryProblem::OtherOwner => "it belongs to another user, who can delete or replace what is in it",
            DirectoryProblem::WritableByOthers => {
                "group or others may write to it and it has no sticky bit, so they can delete what is in it"
            }
        }
    }
}

/// Judges one directory (or symbolic link, for which only the owner counts: its mode means
/// nothing) by its owner and mode, for a process with effective user id `euid`.
pub fn directory_problem(owner: u32, mode: u32, is_symlink: bool, euid: u32) -> Option<DirectoryProblem> {
    if owner != euid && owner != 0 {
        return Some(DirectoryProblem::OtherOwner);
    }
    let sticky = mode & 0o1000 != 0;
    if !is_symlink && mode & 0o022 != 0 && !sticky {
        return Some(DirectoryProblem::WritableByOthers);
    }
    None
}

/// The directories iceoryx2 uses with `config`: its root, the service and node directories
/// below it, and `/dev/shm` (where its segments are). [`check_ipc_directories`] checks each with
/// every ancestor.
pub fn ipc_directories(config: &Config) -> Vec<PathBuf> {
    vec![
        PathBuf::from(config.global.root_path().as_str()),
        PathBuf::from(config.global.service_dir().as_str()),
        PathBuf::from(config.global.node_dir().as_str()),
        PathBuf::from("/dev/shm"),
    ]
}

fn unsafe_directory(path: &Path, detail: String) -> IpcError {
    IpcError::UnsafeDirectory { path: path.to_path_buf(), detail }
}

/// Checks one path as the module docs say, walking it from `/`: each existing component, and,
/// for a symbolic link, the link and then the directory it leads to (with its own ancestors).
/// A component that does not exist ends the walk: iceoryx2 creates it, as this user.
fn check_path(path: &Path, euid: u32, checked: &mut BTreeSet<PathBuf>) -> Result<(), IpcError> {
    let mut prefix = PathBuf::new();
    for component in path.components() {
        prefix.push(component);
        if !checked.insert(prefix.clone()) {
            continue;
        }
        let meta = match std::fs::symlink_metadata(&prefix) {
            Ok(meta) => meta,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(unsafe_directory(&prefix, format!("cannot inspect it: {e}"))),
        };
        let is_symlink = meta.file_type().is_symlink();
        let mode = meta.permissions().mode() & 0o7777;
        if let Some(problem) = directory_problem(meta.uid(), mode, is_symlink, euid) {
            return Err(unsafe_directory(
                &prefix,
                format!(
                    "owned by uid {} with mode {mode:04o}: {}; iceoryx2 keeps this system's files there, so that \
                     user could cut its processes off. Remove it as its owner or as root (or give it to this user \
                     or root and take write access from group and others), then start again",
                    meta.uid(),
                    problem.explain()
                ),
            ));
        }
        if is_symlink {
            // A canonical path has no links left, so this recursion is one level deep.
            match std::fs::canonicalize(&prefix) {
                Ok(target) => {
                    check_path(&target, euid, checked)?;
                    prefix = target;
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
                Err(e) => return Err(unsafe_directory(&prefix, format!("cannot resolve the link: {e}"))),
            }
        }
    }
    Ok(())
}

/// Checks every directory of [`ipc_directories`] and its ancestors (see the module docs).
/// Set-up only (allocates, reads file metadata).
///
/// # Errors
/// [`IpcError::UnsafeDirectory`] naming the first directory that fails, its owner and mode, why
/// it is unsafe and the fix.
pub fn check_ipc_directories(config: &Config) -> Result<(), IpcError> {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    let mut checked = BTreeSet::new();
    for dir in ipc_directories(config) {
        check_path(&dir, euid, &mut checked)?;
    }
    Ok(())
}

/// The entries of iceoryx2's node directory now (empty when it does not exist yet).
pub(super) fn node_dir_entries(config: &Config) -> BTreeSet<OsString> {
    let dir = PathBuf::from(config.global.node_dir().as_str());
    std::fs::read_dir(dir).map(|entries| entries.flatten().map(|e| e.file_name()).collect()).unwrap_or_default()
}

/// After a failed node creation: removes the details file (and then the directory, if nothing
/// else is in it) of every node directory that was not in `before`, belongs to this process (its
/// name is the node id, which holds the creator's process id as iceoryx2 computes it) and has no
/// monitor token (a node that was created has one). Node creation in this process is serialized
/// by the caller, so such a directory is the failed attempt's. Returns how many were removed.
pub(super) fn remove_failed_node_details(config: &Config, before: &BTreeSet<OsString>) -> usize {
    use iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
    let Ok(me) = UniqueSystemId::new() else { return 0 };
    let my_pid = me.pid().value();
    let node_dir = PathBuf::from(config.global.node_dir().as_str());
    let prefix = config.global.prefix.as_str();
    let details = format!("{prefix}node{}", config.global.node.static_config_suffix.as_str());
    let monitor_suffix = config.global.node.monitor_suffix.as_str();
    let Ok(entries) = std::fs::read_dir(&node_dir) else { return 0 };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        if before.contains(&name) || !entry.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let Some(id) = name.to_str().and_then(|n| n.parse::<u128>().ok()) else { continue };
        if UniqueSystemId::from(id).pid().value() != my_pid {
            continue;
        }
        let token = node_dir.join(format!("{prefix}{}{monitor_suffix}", name.to_string_lossy()));
        if token.exists() {
            continue;
        }
        let file = entry.path().join(&details);
        match std::fs::remove_file(&file) {
            Ok(()) => {
                removed += 1;
                log::debug!("{}: removed after the failed node creation", file.display());
                // Only if empty: anything else in it is not what the failed attempt wrote.
                let _ = std::fs::remove_dir(entry.path());
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => log::warn!("{}: cannot remove after the failed node creation: {e}", file.display()),
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    const ME: u32 = 1000;
    const OTHER: u32 = 65534;

    #[test]
    fn a_directory_of_this_user_or_root_closed_to_others_is_safe() {
        assert_eq!(directory_problem(ME, 0o750, false, ME), None);
        assert_eq!(directory_problem(ME, 0o700, false, ME), None);
        assert_eq!(directory_problem(0, 0o755, false, ME), None);
    }

    #[test]
    fn a_world_writable_directory_is_safe_only_with_the_sticky_bit() {
        // How /tmp and /dev/shm are made.
        assert_eq!(directory_problem(0, 0o1777, false, ME), None);
        assert_eq!(directory_problem(0, 0o777, false, ME), Some(DirectoryProblem::WritableByOthers));
        assert_eq!(directory_problem(ME, 0o777, false, ME), Some(DirectoryProblem::WritableByOthers));
        assert_eq!(directory_problem(ME, 0o770, false, ME), Some(DirectoryProblem::WritableByOthers));
        assert_eq!(directory_problem(ME, 0o752, false, ME), Some(DirectoryProblem::WritableByOthers));
    }

    #[test]
    fn a_directory_of_another_user_is_unsafe_whatever_its_mode() {
        // Even sticky: the sticky bit does not stop a directory's owner.
        for mode in [0o700, 0o755, 0o777, 0o1777] {
            assert_eq!(directory_problem(OTHER, mode, false, ME), Some(DirectoryProblem::OtherOwner), "{mode:o}");
        }
        // Root refuses other users' directories too.
        assert_eq!(directory_problem(OTHER, 0o755, false, 0), Some(DirectoryProblem::OtherOwner));
    }

    #[test]
    fn a_symbolic_link_counts_by_its_owner_only() {
        assert_eq!(directory_problem(ME, 0o777, true, ME), None);
        assert_eq!(directory_problem(OTHER, 0o777, true, ME), Some(DirectoryProblem::OtherOwner));
    }

    /// A configuration whose iceoryx2 root is `root`.
    fn config_with_root(root: &Path) -> Config {
        use iceoryx2::prelude::SemanticString as _;
        let mut config = Config::default();
        let text = format!("{}/", root.display());
        config.global.set_root_path(&iceoryx2::prelude::Path::new(text.as_bytes()).unwrap());
        config
    }

    #[test]
    fn a_root_directory_open_to_others_is_refused_naming_it_its_mode_and_the_fix() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iceoryx2");
        std::fs::create_dir(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = check_ipc_directories(&config_with_root(&root)).unwrap_err().to_string();
        assert!(err.contains(&root.display().to_string()), "{err}");
        assert!(err.contains("mode 0777") && err.contains("no sticky bit"), "{err}");
        assert!(err.contains("Remove it as its owner or as root"), "{err}");
        // Closed to others, the same directory is accepted.
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o750)).unwrap();
        check_ipc_directories(&config_with_root(&root)).unwrap();
    }

    #[test]
    fn a_node_directory_open_to_others_below_a_good_root_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iceoryx2");
        std::fs::create_dir_all(root.join("nodes")).unwrap();
        std::fs::set_permissions(root.join("nodes"), std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = check_ipc_directories(&config_with_root(&root)).unwrap_err().to_string();
        assert!(err.contains(&root.join("nodes").display().to_string()), "{err}");
    }

    #[test]
    fn a_root_that_does_not_exist_yet_is_accepted_below_a_safe_parent() {
        let dir = tempfile::tempdir().unwrap();
        check_ipc_directories(&config_with_root(&dir.path().join("not-yet"))).unwrap();
    }

    #[test]
    fn a_link_to_a_directory_open_to_others_is_refused_naming_the_target() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("elsewhere");
        std::fs::create_dir(&target).unwrap();
        std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o777)).unwrap();
        let link = dir.path().join("iceoryx2");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let err = check_ipc_directories(&config_with_root(&link)).unwrap_err().to_string();
        assert!(err.contains(&std::fs::canonicalize(&target).unwrap().display().to_string()), "{err}");
    }

    /// Needs root (to give a directory away); prints a note and checks nothing else otherwise.
    #[test]
    fn a_root_directory_of_another_user_is_refused_even_closed_to_others() {
        // SAFETY: geteuid has no preconditions and cannot fail.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("note: not root, so no directory can be given to another user; the owner case is covered above");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iceoryx2");
        std::fs::create_dir(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::os::unix::fs::chown(&root, Some(OTHER), Some(OTHER)).unwrap();
        let err = check_ipc_directories(&config_with_root(&root)).unwrap_err().to_string();
        assert!(err.contains(&root.display().to_string()) && err.contains("uid 65534"), "{err}");
        assert!(err.contains("belongs to another user"), "{err}");
    }
}
