//! The coordinator's data directory.
//!
//! ```text
//! DATA/
//!   registry.db             the run registry (SQLite)
//!   runs/ID/                run ID's run directory (strata_core::RunDir)
//!   runs/ID-ROLE-SLOT.log   the output of one of its processes
//! ```

use crate::role::Role;
use std::path::{Path, PathBuf};
use strata_core::RunDir;

#[derive(Clone, Debug)]
pub struct DataDir {
    root: PathBuf,
}

impl DataDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn registry(&self) -> PathBuf {
        self.root.join("registry.db")
    }

    /// Where run directories and process logs live.
    pub fn runs(&self) -> PathBuf {
        self.root.join("runs")
    }

    pub fn run(&self, id: i64) -> RunDir {
        RunDir::new(self.runs().join(id.to_string()))
    }

    pub fn log(&self, id: i64, role: Role, slot: u32) -> PathBuf {
        self.runs().join(format!("{id}-{role}-{slot}.log"))
    }

    /// `path` as replies show it: relative to the data dir (host paths stay on the host).
    pub fn relative(&self, path: &Path) -> String {
        path.strip_prefix(&self.root)
            .unwrap_or(path)
            .display()
            .to_string()
    }

    /// The highest run id that run directories or logs in [`Self::runs`] carry (0: none):
    /// ids up to it are not handed out again, even by a registry that lost track of them.
    pub fn highest_run_id(&self) -> std::io::Result<i64> {
        let mut highest = 0;
        for entry in std::fs::read_dir(self.runs())?.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            let digits = name
                .split(|c: char| !c.is_ascii_digit())
                .next()
                .unwrap_or("");
            if let Ok(id) = digits.parse::<i64>() {
                highest = highest.max(id);
            }
        }
        Ok(highest)
    }

    /// The role and slot of run `id` whose log a file named `name` in [`Self::runs`] is.
    pub fn log_of(id: i64, name: &str) -> Option<(Role, u32)> {
        let rest = name.strip_prefix(&format!("{id}-"))?.strip_suffix(".log")?;
        let (role, slot) = rest.split_once('-')?;
        Some((Role::parse(role)?, slot.parse().ok()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_names_read_back() {
        let data = DataDir::new("/d");
        let log = data.log(7, Role::Actor, 3);
        let name = log.file_name().unwrap().to_str().unwrap();
        assert_eq!(DataDir::log_of(7, name), Some((Role::Actor, 3)));
        assert_eq!(DataDir::log_of(17, name), None);
        assert_eq!(DataDir::log_of(7, "7-driver-0.log"), None);
        assert_eq!(data.relative(&log), "runs/7-actor-3.log");
    }

    #[test]
    fn the_highest_id_counts_directories_and_logs() {
        let dir = tempfile::tempdir().unwrap();
        let data = DataDir::new(dir.path());
        std::fs::create_dir_all(data.run(3).root()).unwrap();
        std::fs::write(data.log(12, Role::Learner, 0), "").unwrap();
        std::fs::write(data.runs().join("notes.txt"), "").unwrap();
        assert_eq!(data.highest_run_id().unwrap(), 12);
    }
}
