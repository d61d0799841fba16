//! Scratch directories for the integration tests. A test writes drives, checkpoints and reports
//! of up to a few hundred MB; left behind, every run of the suite would add them to the disk
//! again. So a test's directory is removed when the test ends, and a directory shared by the
//! tests of one process is removed by the next run of the same test binary.

// The suite and the MPI test binary each use a subset of it.
#![allow(dead_code)]

use std::ops::Deref;
use std::path::{Path, PathBuf};

/// One test's scratch directory, unique to the call and removed on drop — also when the test
/// fails and unwinds.
pub struct Scratch(tempfile::TempDir);

impl Scratch {
    /// A new empty directory `tcdepth_{name}_XXXXXX` under the system's temporary directory.
    pub fn new(name: &str) -> Scratch {
        let dir = tempfile::Builder::new()
            .prefix(&format!("tcdepth_{name}_"))
            .tempdir()
            .unwrap_or_else(|e| panic!("create a scratch directory for {name}: {e}"));
        Scratch(dir)
    }

    pub fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.path()
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        self.0.path()
    }
}

/// An empty directory `tcdepth_{name}_{pid}` for a fixture that lives as long as the process (a
/// `static`, never dropped). Directories of the same name left by processes that are no longer
/// running are removed first, so at most one per running process remains.
pub fn per_process(name: &str) -> PathBuf {
    let tmp = std::env::temp_dir();
    let prefix = format!("tcdepth_{name}_");
    sweep_dead(&tmp, &prefix);
    let dir = tmp.join(format!("{prefix}{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
    dir
}

/// Removes `{prefix}{pid}` directories whose process has ended. Only where `/proc` says which
/// processes run; elsewhere nothing is removed rather than a running test's fixture.
fn sweep_dead(tmp: &Path, prefix: &str) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(tmp) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}
