//! What keeps one run's files to the user running it: a lock per run id (two runs
//! with the same id would share one iceoryx2 domain and mix their messages), and
//! the checks on iceoryx2's files that another local user could otherwise read,
//! replace or pre-create (docs/reliability.md, the threat model).

use std::fs::{File, OpenOptions};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// The effective user id of this process.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// `dir` may hold this user's private files: it is a directory (not a link) owned by
/// this user and neither its group nor others may write to it.
pub fn check_private_dir(dir: &Path) -> Result<()> {
    let m = std::fs::symlink_metadata(dir)
        .with_context(|| format!("{}: cannot read its metadata", dir.display()))?;
    if !m.is_dir() {
        bail!("{}: is not a directory", dir.display());
    }
    if m.uid() != euid() {
        bail!(
            "{}: belongs to uid {}, not to this user (uid {}): another user made it, and could read or replace what is kept there; remove it",
            dir.display(),
            m.uid(),
            euid()
        );
    }
    if m.mode() & 0o022 != 0 {
        bail!(
            "{}: mode {:o} lets its group or others write to it; it must be {:o} or stricter",
            dir.display(),
            m.mode() & 0o7777,
            0o755
        );
    }
    Ok(())
}

/// This user's folder for the orchestrator's own files (run locks):
/// `$TMPDIR/pixelstage-<uid>`, mode 0700, made if missing and checked.
pub fn private_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("pixelstage-{}", euid()));
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
    }
    check_private_dir(&dir)?;
    Ok(dir)
}

/// A held lock on a run id: while it lives, no other run on this machine (of this
/// user) can take the same id.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
}

impl RunLock {
    /// Take the lock of `run_id` in `dir`, or fail naming the run holding it.
    pub fn acquire_in(dir: &Path, run_id: &str) -> Result<RunLock> {
        let path = dir.join(format!("{run_id}.lock"));
        // A lock file removed by the run that held it between our open and our lock
        // is a stale inode: open again (at most a few times; each round means another
        // run came and went).
        for _ in 0..8 {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .mode(0o600)
                .custom_flags(libc::O_NOFOLLOW)
                .open(&path)
                .with_context(|| format!("cannot open the run lock {}", path.display()))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    bail!(
                        "--run-id {run_id}: a run with this id is already running on this machine ({}lock {} held); use another id",
                        if holder.trim().is_empty() {
                            String::new()
                        } else {
                            format!("pid {}, ", holder.trim())
                        },
                        path.display()
                    );
                }
                Err(std::fs::TryLockError::Error(e)) => {
                    return Err(e).with_context(|| format!("cannot lock {}", path.display()))
                }
            }
            let same = match (file.metadata(), std::fs::symlink_metadata(&path)) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if !same {
                continue;
            }
            use std::io::Write as _;
            let mut f = &file;
            let _ = f.set_len(0);
            let _ = writeln!(f, "{}", std::process::id());
            return Ok(RunLock { file, path });
        }
        bail!(
            "--run-id {run_id}: cannot take the run lock {} (it keeps being replaced)",
            path.display()
        )
    }

    /// Take the lock of `run_id` in this user's [`private_dir`].
    pub fn acquire(run_id: &str) -> Result<RunLock> {
        Self::acquire_in(&private_dir()?, run_id)
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Remove while still holding the lock: a run that opened the file before
        // finds its inode gone and opens the path again.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

/// The folders iceoryx2 keeps a run's files in: its root (`/tmp/iceoryx2`) and
/// `/dev/shm`.
pub fn iceoryx2_dirs() -> [PathBuf; 2] {
    [PathBuf::from("/tmp/iceoryx2"), PathBuf::from("/dev/shm")]
}

/// Before a run's first node: iceoryx2's root, if it exists, is this user's (or
/// root's) and not writable by others, and no file of the run's domain (`prefix`)
/// exists that another user made (it would be read and trusted by this run).
pub fn check_domain_before(prefix: &str) -> Result<()> {
    let [root, shm] = iceoryx2_dirs();
    if let Ok(m) = std::fs::symlink_metadata(&root) {
        if m.uid() != euid() && m.uid() != 0 {
            bail!(
                "{}: belongs to uid {}, not to this user (uid {}) or root: another user made iceoryx2's folder and could read or replace this run's files; remove it",
                root.display(),
                m.uid(),
                euid()
            );
        }
        if m.mode() & 0o002 != 0 && m.mode() & 0o1000 == 0 {
            bail!(
                "{}: mode {:o} lets anyone write to it; it must not be writable by others",
                root.display(),
                m.mode() & 0o7777
            );
        }
    }
    for dir in [&root, &root.join("nodes"), &root.join("services"), &shm] {
        for (path, m) in domain_files(dir, prefix) {
            if m.uid() != euid() {
                bail!(
                    "{}: this run's iceoryx2 file belongs to uid {}, not to this user (uid {}): another user made it before the run; remove it or use another --run-id",
                    path.display(),
                    m.uid(),
                    euid()
                );
            }
        }
    }
    Ok(())
}

/// After a run's first node: iceoryx2 makes its node management segment readable
/// and writable by everyone (mode 0666); this run's are made the owner's alone.
/// Returns how many files were changed.
pub fn restrict_domain_files(prefix: &str) -> Result<usize> {
    let mut changed = 0;
    let [_, shm] = iceoryx2_dirs();
    for (path, m) in domain_files(&shm, prefix) {
        if m.uid() == euid() && m.mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
                .with_context(|| format!("cannot make {} private", path.display()))?;
            changed += 1;
        }
    }
    Ok(changed)
}

/// The entries of `dir` whose names start with `prefix`, with their metadata (not
/// followed through links).
pub fn domain_files(dir: &Path, prefix: &str) -> Vec<(PathBuf, std::fs::Metadata)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    rd.flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| {
            let p = e.path();
            std::fs::symlink_metadata(&p).ok().map(|m| (p, m))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pxs-secure-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("scratch dir");
        d
    }

    #[test]
    fn a_run_id_is_locked_while_its_run_lives_and_free_after() {
        let d = scratch("lock");
        let a = RunLock::acquire_in(&d, "dup").expect("first");
        let e = RunLock::acquire_in(&d, "dup").expect_err("second while the first holds it");
        let msg = format!("{e:#}");
        assert!(
            msg.contains("already running")
                && msg.contains("dup")
                && msg.contains(&std::process::id().to_string()),
            "{msg}"
        );
        // Another id is free.
        let other = RunLock::acquire_in(&d, "other").expect("another id");
        drop(a);
        assert!(
            !d.join("dup.lock").exists(),
            "the lock file goes with its run"
        );
        let again = RunLock::acquire_in(&d, "dup").expect("free again");
        drop((again, other));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_folder_writable_by_others_or_owned_by_another_user_is_not_private() {
        let d = scratch("dir");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).expect("chmod");
        check_private_dir(&d).expect("0700 and ours");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).expect("chmod");
        let e = check_private_dir(&d).expect_err("world-writable");
        assert!(format!("{e}").contains("777"), "{e}");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).expect("chmod");
        if euid() == 0 {
            // Only root can give a folder away.
            std::os::unix::fs::chown(&d, Some(65534), None).expect("chown");
            let e = check_private_dir(&d).expect_err("another user's");
            assert!(format!("{e}").contains("uid 65534"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
