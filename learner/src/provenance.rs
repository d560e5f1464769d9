//! `provenance.json`: what made a run. A new run records strata's version and the git
//! commit it was built from, the MuJoCo library's version, and how it was started (command
//! line, host, time); every later start (a resume, a cluster layer's learner) adds one entry
//! to `starts`. A file that no longer reads is left as it is, with a warning: it is a record,
//! and a run does not fail over it.

use serde::{Deserialize, Serialize};
use std::path::Path;
use strata_core::RunDir;

/// The commit the build saw (`build.rs`; "unknown" outside a git checkout).
const GIT_COMMIT: &str = env!("STRATA_GIT_COMMIT");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Start {
    /// UTC, RFC 3339.
    pub at: String,
    pub unix: u64,
    pub host: String,
    pub command: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub strata_version: String,
    pub git_commit: String,
    pub mujoco_version: String,
    pub created: Start,
    /// Later starts of the run's processes, oldest first.
    #[serde(default)]
    pub starts: Vec<Start>,
}

fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into())
}

/// `unix` seconds as `YYYY-MM-DDTHH:MM:SSZ` (the proleptic Gregorian calendar; days to
/// dates as in Hinnant's `civil_from_days`).
pub fn rfc3339(unix: u64) -> String {
    let (days, secs) = ((unix / 86_400) as i64, unix % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs % 3600 / 60,
        secs % 60
    )
}

impl Start {
    /// This process, now.
    pub fn now() -> Self {
        let unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Self {
            at: rfc3339(unix),
            unix,
            host: host(),
            command: std::env::args().collect(),
        }
    }
}

/// Record this start in `run`'s provenance: a new file for a new run, one more entry in
/// `starts` otherwise.
pub fn record(run: &RunDir, fresh: bool) -> std::io::Result<()> {
    let path = run.provenance();
    let start = Start::now();
    let provenance = if fresh || !path.exists() {
        Provenance {
            strata_version: env!("CARGO_PKG_VERSION").into(),
            git_commit: GIT_COMMIT.into(),
            mujoco_version: strata_actor::env::mujoco::version().into(),
            created: start,
            starts: Vec::new(),
        }
    } else {
        let text = strata_core::fs::read_regular_text(&path, 16 << 20)?;
        match serde_json::from_str::<Provenance>(&text) {
            Ok(mut p) => {
                p.starts.push(start);
                p
            }
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "provenance.json does not read; left as it is");
                return Ok(());
            }
        }
    };
    write(&path, &provenance)
}

/// Written beside and renamed into place: a killed process leaves the old file or the new.
fn write(path: &Path, provenance: &Provenance) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(provenance).map_err(std::io::Error::other)?;
    let staging = path.with_extension("json.tmp");
    std::fs::write(&staging, text + "\n")?;
    std::fs::rename(&staging, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_are_rfc3339_in_utc() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_798_000_000), "2026-12-23T04:26:40Z");
        assert_eq!(rfc3339(4_107_542_399), "2100-02-28T23:59:59Z");
    }

    #[test]
    fn a_new_run_records_its_making_and_later_starts_add_to_it() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        record(&run, true).unwrap();
        let first: Provenance =
            serde_json::from_str(&std::fs::read_to_string(run.provenance()).unwrap()).unwrap();
        assert_eq!(first.strata_version, env!("CARGO_PKG_VERSION"));
        assert!(!first.git_commit.is_empty());
        assert_eq!(first.mujoco_version, "3.17.0");
        assert!(!first.created.command.is_empty() && !first.created.host.is_empty());
        assert!(first.starts.is_empty());
        record(&run, false).unwrap();
        record(&run, false).unwrap();
        let later: Provenance =
            serde_json::from_str(&std::fs::read_to_string(run.provenance()).unwrap()).unwrap();
        assert_eq!(later.created, first.created);
        assert_eq!(later.starts.len(), 2);

        // A file that does not read is kept, not overwritten.
        std::fs::write(run.provenance(), "{ half").unwrap();
        record(&run, false).unwrap();
        assert_eq!(std::fs::read_to_string(run.provenance()).unwrap(), "{ half");
    }
}
