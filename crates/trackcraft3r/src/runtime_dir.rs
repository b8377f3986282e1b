//! A private `XDG_RUNTIME_DIR` for processes started without one.
//!
//! On Linux the Vulkan loader's window-system code (Wayland) looks for `XDG_RUNTIME_DIR` when
//! an instance is created, even for compute: without it Mesa's drivers (lavapipe on a fresh
//! machine or in a container) print `error: XDG_RUNTIME_DIR is invalid or not set in the
//! environment.` once per instance. Programs call [`ensure_runtime_dir`] first thing in
//! `main`, before any thread starts and before the first device is opened.

use std::path::PathBuf;

/// When `XDG_RUNTIME_DIR` is unset, empty or not an absolute path to an existing folder,
/// create a private runtime folder (mode 0700, owned by this user) under the temporary
/// folder, `trackcraft3r-runtime-<uid>`, reused by later runs, and point `XDG_RUNTIME_DIR`
/// at it. Returns the folder it set, `None` when the variable was fine (or on platforms
/// without it). A folder of that name that is not a private folder of this user (a link,
/// another owner, other permissions) is not used: a fresh uniquely named one is made instead.
///
/// It changes the process environment, so call it before starting threads.
pub fn ensure_runtime_dir() -> Option<PathBuf> {
    #[cfg(unix)]
    {
        if let Some(d) = std::env::var_os("XDG_RUNTIME_DIR") {
            let p = PathBuf::from(&d);
            if p.is_absolute() && p.is_dir() {
                return None;
            }
        }
        let dir = unix::private_dir()?;
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
        Some(dir)
    }
    #[cfg(not(unix))]
    {
        None
    }
}

#[cfg(unix)]
mod unix {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    use std::path::{Path, PathBuf};

    /// This process's user id, read from the owner of `/proc/self` (Linux), else of a file
    /// this process creates.
    fn uid(tmp: &Path) -> Option<u32> {
        if let Ok(m) = std::fs::metadata("/proc/self") {
            return Some(m.uid());
        }
        let probe = tmp.join(format!(".trackcraft3r-uid-{}", std::process::id()));
        let f = std::fs::File::create(&probe).ok()?;
        let uid = f.metadata().ok().map(|m| m.uid());
        let _ = std::fs::remove_file(&probe);
        uid
    }

    fn is_private(p: &Path, uid: u32) -> bool {
        match std::fs::symlink_metadata(p) {
            Ok(m) => m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0,
            Err(_) => false,
        }
    }

    fn create(p: &Path) -> bool {
        std::fs::DirBuilder::new().mode(0o700).create(p).is_ok()
    }

    pub(super) fn private_dir() -> Option<PathBuf> {
        let tmp = std::env::temp_dir();
        let uid = uid(&tmp)?;
        let shared = tmp.join(format!("trackcraft3r-runtime-{uid}"));
        if is_private(&shared, uid) || (create(&shared) && is_private(&shared, uid)) {
            return Some(shared);
        }
        // The name is taken by something we must not use: a fresh folder of our own.
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        for i in 0..16u32 {
            let p = tmp.join(format!("trackcraft3r-runtime-{uid}-{}-{nanos}-{i}", std::process::id()));
            if create(&p) && is_private(&p, uid) {
                return Some(p);
            }
        }
        None
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::unix::private_dir;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn the_private_dir_is_a_0700_folder_reused_across_calls() {
        let a = private_dir().expect("a runtime dir");
        let m = std::fs::symlink_metadata(&a).unwrap();
        assert!(m.is_dir());
        assert_eq!(m.permissions().mode() & 0o777, 0o700);
        assert_eq!(private_dir(), Some(a));
    }
}
