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
    }
}
