//! The run registry: one SQLite file under the data dir holding every run, its state and
//! the events that changed it, its checkpoints, its last metrics and summary, and the
//! processes that serve it. Schema changes are numbered migrations, applied in order when
//! the file is opened (SQLite's `user_version` counts those already applied).

use crate::role::Role;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Each entry upgrades the schema by one version. Never edit one that has shipped: append.
const MIGRATIONS: &[&str] = &[
    "CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        config TEXT NOT NULL,
        state TEXT NOT NULL,
        reason TEXT,
        out_dir TEXT NOT NULL,
        created_at INTEGER NOT NULL,
        updated_at INTEGER NOT NULL
    );
    CREATE TABLE events (
        id INTEGER PRIMARY KEY,
        run INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
        at INTEGER NOT NULL,
        kind TEXT NOT NULL,
        detail TEXT NOT NULL
    );
    CREATE INDEX events_by_run ON events(run, id);",
    "ALTER TABLE runs ADD COLUMN layer INTEGER NOT NULL DEFAULT 1;
    ALTER TABLE runs ADD COLUMN epoch INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE runs ADD COLUMN env_steps INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE runs ADD COLUMN metrics TEXT;
    ALTER TABLE runs ADD COLUMN summary TEXT;
    CREATE TABLE checkpoints (
        run INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
        layer INTEGER NOT NULL,
        epoch INTEGER NOT NULL,
        path TEXT NOT NULL,
        at INTEGER NOT NULL,
        PRIMARY KEY (run, layer, epoch)
    );
    CREATE TABLE members (
        run INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
        role TEXT NOT NULL,
        slot INTEGER NOT NULL,
        pid INTEGER NOT NULL,
        started_at INTEGER NOT NULL,
        last_heartbeat INTEGER NOT NULL,
        PRIMARY KEY (run, role, slot)
    );",
    // Frozen layers; the checksum is a u64 in hex (SQLite integers are signed).
    "CREATE TABLE frozen (
        run INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
        layer INTEGER NOT NULL,
        path TEXT NOT NULL,
        checksum TEXT NOT NULL,
        bytes INTEGER NOT NULL,
        version INTEGER NOT NULL,
        summary TEXT NOT NULL,
        at INTEGER NOT NULL,
        PRIMARY KEY (run, layer)
    );",
    // Metrics are stored as the learner's typed row: whole numbers where they count things
    // (earlier versions wrote every value as a float).
    "UPDATE runs SET metrics = json_set(metrics,
        '$.epoch', CAST(json_extract(metrics, '$.epoch') AS INTEGER),
        '$.env_steps', CAST(json_extract(metrics, '$.env_steps') AS INTEGER),
        '$.sac_steps', CAST(json_extract(metrics, '$.sac_steps') AS INTEGER),
        '$.policy_version', CAST(json_extract(metrics, '$.policy_version') AS INTEGER),
        '$.policy_lag', CAST(json_extract(metrics, '$.policy_lag') AS INTEGER))
    WHERE json_valid(metrics);
    UPDATE runs SET metrics = json_set(metrics,
        '$.coverage', CAST(json_extract(metrics, '$.coverage') AS INTEGER))
    WHERE json_valid(metrics) AND json_type(metrics, '$.coverage') = 'real';",
    // Run ids are never reused: SQLite hands a deleted run's id to the next insert, and a
    // new run with an old id would meet the old run's directory and logs.
    "CREATE TABLE id_sequence (name TEXT PRIMARY KEY, last INTEGER NOT NULL);
    INSERT INTO id_sequence VALUES ('runs', COALESCE((SELECT MAX(id) FROM runs), 0));",
    // The secret each process was launched with: a restarted coordinator checks it too.
    "ALTER TABLE members ADD COLUMN token TEXT NOT NULL DEFAULT '';",
];

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("run registry {path}: {source}")]
    Open {
        path: PathBuf,
        source: rusqlite::Error,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "run registry {path} has schema version {found}, newer than this strata understands ({known})"
    )]
    TooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
    #[error("run {0} not found")]
    NotFound(i64),
    #[error("run {id} is {from}; it cannot become {to}")]
    Transition {
        id: i64,
        from: RunState,
        to: RunState,
    },
    #[error("run {id} is {state}; stop it before deleting it")]
    Live { id: i64, state: RunState },
    #[error("run registry: {0}")]
    Sql(#[from] rusqlite::Error),
    #[error("run registry holds an unknown {what} `{value}`")]
    Unknown { what: &'static str, value: String },
    #[error("run registry: {0}")]
    Corrupt(String),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RunState {
    Pending,
    Running,
    Stopping,
    Stopped,
    Succeeded,
    Failed,
}

impl RunState {
    pub const ALL: [RunState; 6] = [
        Self::Pending,
        Self::Running,
        Self::Stopping,
        Self::Stopped,
        Self::Succeeded,
        Self::Failed,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pending => "PENDING",
            Self::Running => "RUNNING",
            Self::Stopping => "STOPPING",
            Self::Stopped => "STOPPED",
            Self::Succeeded => "SUCCEEDED",
            Self::Failed => "FAILED",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|st| st.as_str() == s)
    }

    /// Stopped, succeeded and failed runs never change again.
    pub fn is_final(self) -> bool {
        matches!(self, Self::Stopped | Self::Succeeded | Self::Failed)
    }

    pub fn can_become(self, next: RunState) -> bool {
        use RunState::*;
        matches!(
            (self, next),
            (Pending, Running | Stopping | Stopped | Failed)
                | (Running, Stopping | Succeeded | Failed)
                | (Stopping, Stopped | Failed)
        )
    }
}

impl std::fmt::Display for RunState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct RunRecord {
    pub id: i64,
    pub name: String,
    /// The run's TOML config, fully resolved.
    pub config: String,
    pub state: RunState,
    /// Why a run failed or was stopped.
    pub reason: Option<String>,
    pub out_dir: String,
    pub created_at: i64,
    pub updated_at: i64,
    pub layer: u32,
    pub epoch: u64,
    pub env_steps: u64,
    /// The last epoch's metrics, as JSON.
    pub metrics: Option<String>,
    /// `summary.json` once the run has finished.
    pub summary: Option<String>,
}

/// What an event records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EventKind {
    /// The run changed state.
    State,
    /// The learner finished an epoch.
    Epoch,
    /// The learner wrote a checkpoint.
    Checkpoint,
    /// A process joined the run.
    Joined,
    /// A process registered with the coordinator.
    Registered,
    /// A process left the run.
    Left,
    /// The learner was restarted from its checkpoint.
    Restart,
    /// A layer was frozen.
    Frozen,
    /// The run moved on to another layer.
    Layer,
    /// The coordinator restarted and adopted the run's processes.
    Coordinator,
}

impl EventKind {
    pub const ALL: [EventKind; 10] = [
        Self::State,
        Self::Epoch,
        Self::Checkpoint,
        Self::Joined,
        Self::Registered,
        Self::Left,
        Self::Restart,
        Self::Frozen,
        Self::Layer,
        Self::Coordinator,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::State => "state",
            Self::Epoch => "epoch",
            Self::Checkpoint => "checkpoint",
            Self::Joined => "joined",
            Self::Registered => "registered",
            Self::Left => "left",
            Self::Restart => "restart",
            Self::Frozen => "frozen",
            Self::Layer => "layer",
            Self::Coordinator => "coordinator",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    pub at: i64,
    pub kind: EventKind,
    pub detail: String,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Member {
    pub role: Role,
    pub slot: u32,
    pub pid: u32,
    /// The secret it was launched with.
    pub token: String,
    pub started_at: i64,
    pub last_heartbeat: i64,
}

/// A finished layer's frozen weights as registered.
#[derive(Clone, Debug, PartialEq)]
pub struct Frozen {
    pub layer: u32,
    /// The blob in the run directory's `frozen/`.
    pub path: String,
    /// FNV-1a of the blob's bytes.
    pub checksum: u64,
    pub bytes: u64,
    /// The policy version it was frozen at.
    pub version: u64,
    /// The layer's summary.json.
    pub summary: String,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub layer: u32,
    pub epoch: u64,
    pub path: String,
}

fn now() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

const RUN_COLUMNS: &str = "id, name, config, state, reason, out_dir, created_at, updated_at, layer, epoch, env_steps, metrics, summary";

fn run_from_row(row: &rusqlite::Row) -> rusqlite::Result<(RunRecord, String)> {
    let state: String = row.get(3)?;
    Ok((
        RunRecord {
            id: row.get(0)?,
            name: row.get(1)?,
            config: row.get(2)?,
            state: RunState::Pending,
            reason: row.get(4)?,
            out_dir: row.get(5)?,
            created_at: row.get(6)?,
            updated_at: row.get(7)?,
            layer: row.get(8)?,
            epoch: row.get(9)?,
            env_steps: row.get(10)?,
            metrics: row.get(11)?,
            summary: row.get(12)?,
        },
        state,
    ))
}

fn with_state((mut run, state): (RunRecord, String)) -> Result<RunRecord, RegistryError> {
    run.state = RunState::parse(&state).ok_or(RegistryError::Unknown {
        what: "state",
        value: state,
    })?;
    Ok(run)
}

fn role(value: String) -> Result<Role, RegistryError> {
    Role::parse(&value).ok_or(RegistryError::Unknown {
        what: "role",
        value,
    })
}

pub struct Registry {
    conn: Connection,
    /// Dropped with the registry, which ends its checkpointer (after a last checkpoint).
    _checkpointer: mpsc::Sender<()>,
}

/// How often the write-ahead log is copied into the database file.
const CHECKPOINT_EVERY: Duration = Duration::from_secs(1);

/// Copies the write-ahead log into the database, with the file system syncs that takes, on
/// a connection and thread of its own: the coordinator's requests commit without waiting for
/// the disk (WAL with `synchronous = NORMAL` syncs only at checkpoints). A commit survives the
/// coordinator being killed; only a crash of the machine can lose the last second's.
fn spawn_checkpointer(path: &Path) -> Result<mpsc::Sender<()>, RegistryError> {
    let open_err = |source| RegistryError::Open {
        path: path.to_path_buf(),
        source,
    };
    let conn = Connection::open(path).map_err(open_err)?;
    conn.execute_batch("PRAGMA busy_timeout = 5000;")
        .map_err(open_err)?;
    let (tx, rx) = mpsc::channel::<()>();
    let checkpoint = move || {
        let done = conn.query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |r| r.get::<_, i64>(0));
        if let Err(e) = done {
            tracing::warn!(error = %e, "registry checkpoint");
        }
    };
    std::thread::Builder::new()
        .name("registry-checkpoint".into())
        .spawn(move || {
            let _span = tracing::info_span!("registry_checkpoint").entered();
            while let Err(mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(CHECKPOINT_EVERY) {
                checkpoint();
            }
            checkpoint();
        })
        .map_err(|source| RegistryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(tx)
}

impl Registry {
    /// Open (creating if needed) the registry file and bring its schema up to date.
    pub fn open(path: &Path) -> Result<Self, RegistryError> {
        let open_err = |source| RegistryError::Open {
            path: path.to_path_buf(),
            source,
        };
        let mut conn = Connection::open(path).map_err(open_err)?;
        // A file that is not a database fails here, with its name, before anything is written.
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(open_err)?;
        let known = MIGRATIONS.len() as i64;
        if version > known {
            return Err(RegistryError::TooNew {
                path: path.to_path_buf(),
                found: version,
                known,
            });
        }
        conn.execute_batch(
            "PRAGMA foreign_keys = ON; PRAGMA journal_mode = WAL; PRAGMA busy_timeout = 5000;
             PRAGMA synchronous = NORMAL; PRAGMA wal_autocheckpoint = 0;",
        )
        .map_err(open_err)?;
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(version as usize) {
            let tx = conn.transaction().map_err(open_err)?;
            tx.execute_batch(sql).map_err(open_err)?;
            tx.pragma_update(None, "user_version", i as i64 + 1)
                .map_err(open_err)?;
            tx.commit().map_err(open_err)?;
        }
        let checkpointer = spawn_checkpointer(path)?;
        Ok(Self {
            conn,
            _checkpointer: checkpointer,
        })
    }

    pub fn schema_version(&self) -> Result<i64, RegistryError> {
        Ok(self
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))?)
    }

    pub fn create_run(
        &self,
        name: &str,
        config: &str,
        out_dir: &str,
    ) -> Result<RunRecord, RegistryError> {
        let t = now();
        let tx = self.conn.unchecked_transaction()?;
        let id: i64 = tx.query_row(
            "UPDATE id_sequence SET last = MAX(last, (SELECT COALESCE(MAX(id), 0) FROM runs)) + 1
             WHERE name = 'runs' RETURNING last",
            [],
            |r| r.get(0),
        )?;
        tx.execute("INSERT INTO runs (id, name, config, state, out_dir, created_at, updated_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?6)", params![id, name, config, RunState::Pending.as_str(), out_dir, t])?;
        tx.commit()?;
        self.event(id, EventKind::State, RunState::Pending.as_str())?;
        self.get(id)
    }

    /// Never hand out ids up to `id` (say, of run directories a lost registry left behind).
    pub fn reserve_ids_through(&self, id: i64) -> Result<(), RegistryError> {
        self.conn.execute(
            "UPDATE id_sequence SET last = MAX(last, ?1) WHERE name = 'runs'",
            [id],
        )?;
        Ok(())
    }

    pub fn set_out_dir(&self, id: i64, out_dir: &str) -> Result<(), RegistryError> {
        let n = self.conn.execute(
            "UPDATE runs SET out_dir = ?2 WHERE id = ?1",
            params![id, out_dir],
        )?;
        if n == 0 {
            Err(RegistryError::NotFound(id))
        } else {
            Ok(())
        }
    }

    pub fn get(&self, id: i64) -> Result<RunRecord, RegistryError> {
        let row = self
            .conn
            .query_row(
                &format!("SELECT {RUN_COLUMNS} FROM runs WHERE id = ?1"),
                [id],
                run_from_row,
            )
            .optional()?;
        with_state(row.ok_or(RegistryError::NotFound(id))?)
    }

    /// Every run, oldest first; only those in `states` when it is not empty.
    pub fn list(&self, states: &[RunState]) -> Result<Vec<RunRecord>, RegistryError> {
        let mut stmt = self
            .conn
            .prepare(&format!("SELECT {RUN_COLUMNS} FROM runs ORDER BY id"))?;
        let rows = stmt
            .query_map([], run_from_row)?
            .collect::<Result<Vec<_>, _>>()?;
        let runs = rows
            .into_iter()
            .map(with_state)
            .collect::<Result<Vec<_>, _>>()?;
        Ok(runs
            .into_iter()
            .filter(|r| states.is_empty() || states.contains(&r.state))
            .collect())
    }

    /// Move a run to `next`, if its state allows it, and record why.
    pub fn set_state(
        &self,
        id: i64,
        next: RunState,
        reason: Option<&str>,
    ) -> Result<RunRecord, RegistryError> {
        let run = self.get(id)?;
        if !run.state.can_become(next) {
            return Err(RegistryError::Transition {
                id,
                from: run.state,
                to: next,
            });
        }
        self.conn.execute("UPDATE runs SET state = ?2, reason = COALESCE(?3, reason), updated_at = ?4 WHERE id = ?1", params![id, next.as_str(), reason, now()])?;
        let detail = match reason {
            Some(r) => format!("{next}: {r}"),
            None => next.to_string(),
        };
        self.event(id, EventKind::State, &detail)?;
        self.get(id)
    }

    pub fn record_progress(
        &self,
        id: i64,
        layer: u32,
        epoch: u64,
        env_steps: u64,
        metrics_json: &str,
    ) -> Result<(), RegistryError> {
        let n = self.conn.execute("UPDATE runs SET layer = ?2, epoch = ?3, env_steps = ?4, metrics = ?5, updated_at = ?6 WHERE id = ?1", params![id, layer, epoch, env_steps, metrics_json, now()])?;
        if n == 0 {
            Err(RegistryError::NotFound(id))
        } else {
            Ok(())
        }
    }

    pub fn set_summary(&self, id: i64, summary_json: &str) -> Result<(), RegistryError> {
        let n = self.conn.execute(
            "UPDATE runs SET summary = ?2, updated_at = ?3 WHERE id = ?1",
            params![id, summary_json, now()],
        )?;
        if n == 0 {
            Err(RegistryError::NotFound(id))
        } else {
            Ok(())
        }
    }

    pub fn record_checkpoint(
        &self,
        id: i64,
        layer: u32,
        epoch: u64,
        path: &str,
    ) -> Result<(), RegistryError> {
        self.get(id)?;
        self.conn.execute("INSERT OR REPLACE INTO checkpoints (run, layer, epoch, path, at) VALUES (?1, ?2, ?3, ?4, ?5)", params![id, layer, epoch, path, now()])?;
        Ok(())
    }

    pub fn last_checkpoint(&self, id: i64) -> Result<Option<Checkpoint>, RegistryError> {
        self.get(id)?;
        Ok(self
            .conn
            .query_row("SELECT layer, epoch, path FROM checkpoints WHERE run = ?1 ORDER BY layer DESC, epoch DESC LIMIT 1", [id], |r| Ok(Checkpoint { layer: r.get(0)?, epoch: r.get(1)?, path: r.get(2)? }))
            .optional()?)
    }

    /// The checkpoint the learner of `layer` last reported.
    pub fn last_checkpoint_of(
        &self,
        id: i64,
        layer: u32,
    ) -> Result<Option<Checkpoint>, RegistryError> {
        self.get(id)?;
        Ok(self
            .conn
            .query_row("SELECT layer, epoch, path FROM checkpoints WHERE run = ?1 AND layer = ?2 ORDER BY epoch DESC LIMIT 1", params![id, layer], |r| Ok(Checkpoint { layer: r.get(0)?, epoch: r.get(1)?, path: r.get(2)? }))
            .optional()?)
    }

    /// Register a finished layer's frozen weights (replacing an earlier registration of it).
    pub fn register_frozen(&self, id: i64, f: &Frozen) -> Result<(), RegistryError> {
        self.get(id)?;
        self.conn.execute(
            "INSERT OR REPLACE INTO frozen (run, layer, path, checksum, bytes, version, summary, at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![id, f.layer, f.path, format!("{:016x}", f.checksum), f.bytes as i64, f.version as i64, f.summary, now()],
        )?;
        Ok(())
    }

    /// The run's frozen layers, bottom first.
    pub fn frozen(&self, id: i64) -> Result<Vec<Frozen>, RegistryError> {
        let mut stmt = self.conn.prepare("SELECT layer, path, checksum, bytes, version, summary FROM frozen WHERE run = ?1 ORDER BY layer")?;
        let rows = stmt.query_map([id], |r| {
            Ok((
                r.get::<_, u32>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, i64>(3)?,
                r.get::<_, i64>(4)?,
                r.get::<_, String>(5)?,
            ))
        })?;
        rows.map(|row| {
            let (layer, path, checksum, bytes, version, summary) = row?;
            let checksum = u64::from_str_radix(&checksum, 16).map_err(|_| {
                RegistryError::Corrupt(format!(
                    "frozen layer {layer} of run {id}: checksum `{checksum}`"
                ))
            })?;
            Ok(Frozen {
                layer,
                path,
                checksum,
                bytes: bytes as u64,
                version: version as u64,
                summary,
            })
        })
        .collect()
    }

    /// The run moves on to `layer`: its progress counters start again.
    pub fn set_layer(&self, id: i64, layer: u32) -> Result<(), RegistryError> {
        let n = self.conn.execute("UPDATE runs SET layer = ?2, epoch = 0, env_steps = 0, metrics = NULL, updated_at = ?3 WHERE id = ?1", params![id, layer, now()])?;
        if n == 0 {
            Err(RegistryError::NotFound(id))
        } else {
            Ok(())
        }
    }

    /// A process joined the run (`slot`: its index among its role's), or replaced the one in
    /// that slot.
    pub fn join(
        &self,
        id: i64,
        role: Role,
        slot: u32,
        pid: u32,
        token: &str,
    ) -> Result<(), RegistryError> {
        self.get(id)?;
        self.conn.execute(
            "INSERT OR REPLACE INTO members (run, role, slot, pid, token, started_at, last_heartbeat)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?6)",
            params![id, role.as_str(), slot, pid, token, now()],
        )?;
        self.event(id, EventKind::Joined, &format!("{role} {slot} (pid {pid})"))
    }

    pub fn heartbeat(&self, id: i64, role: Role, slot: u32) -> Result<(), RegistryError> {
        self.conn.execute(
            "UPDATE members SET last_heartbeat = ?4 WHERE run = ?1 AND role = ?2 AND slot = ?3",
            params![id, role.as_str(), slot, now()],
        )?;
        Ok(())
    }

    /// A process left the run; `why` goes into the run's events ("exited 0", "killed by
    /// signal 9").
    pub fn leave(&self, id: i64, role: Role, slot: u32, why: &str) -> Result<(), RegistryError> {
        self.conn.execute(
            "DELETE FROM members WHERE run = ?1 AND role = ?2 AND slot = ?3",
            params![id, role.as_str(), slot],
        )?;
        self.event(id, EventKind::Left, &format!("{role} {slot}: {why}"))
    }

    pub fn members(&self, id: i64) -> Result<Vec<Member>, RegistryError> {
        let mut stmt = self.conn.prepare("SELECT role, slot, pid, token, started_at, last_heartbeat FROM members WHERE run = ?1 ORDER BY role, slot")?;
        let rows = stmt.query_map([id], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get(1)?,
                r.get(2)?,
                r.get(3)?,
                r.get(4)?,
                r.get(5)?,
            ))
        })?;
        rows.map(|row| {
            let (r, slot, pid, token, started_at, last_heartbeat) = row?;
            Ok(Member {
                role: role(r)?,
                slot,
                pid,
                token,
                started_at,
                last_heartbeat,
            })
        })
        .collect()
    }

    pub fn event(&self, id: i64, kind: EventKind, detail: &str) -> Result<(), RegistryError> {
        self.conn.execute(
            "INSERT INTO events (run, at, kind, detail) VALUES (?1, ?2, ?3, ?4)",
            params![id, now(), kind.as_str(), detail],
        )?;
        Ok(())
    }

    /// The run's events after event number `after` (0: all), oldest first, with their numbers.
    pub fn events(&self, id: i64, after: i64) -> Result<Vec<(i64, Event)>, RegistryError> {
        self.get(id)?;
        let mut stmt = self.conn.prepare(
            "SELECT id, at, kind, detail FROM events WHERE run = ?1 AND id > ?2 ORDER BY id",
        )?;
        let rows = stmt.query_map(params![id, after], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get::<_, String>(2)?, r.get(3)?))
        })?;
        rows.map(|row| {
            let (number, at, kind, detail) = row?;
            let kind = EventKind::parse(&kind).ok_or(RegistryError::Unknown {
                what: "event kind",
                value: kind,
            })?;
            Ok((number, Event { at, kind, detail }))
        })
        .collect()
    }

    /// How many processes have joined the run in (`role`, `slot`), the current one included.
    pub fn times_joined(&self, id: i64, role: Role, slot: u32) -> Result<u64, RegistryError> {
        let prefix = format!("{role} {slot} (%");
        Ok(self.conn.query_row(
            "SELECT COUNT(*) FROM events WHERE run = ?1 AND kind = 'joined' AND detail LIKE ?2",
            params![id, prefix],
            |r| r.get(0),
        )?)
    }

    /// How many of the run's events are of `kind`.
    pub fn count_events(&self, id: i64, kind: EventKind) -> Result<u64, RegistryError> {
        Ok(self.conn.query_row(
            "SELECT COUNT(*) FROM events WHERE run = ?1 AND kind = ?2",
            params![id, kind.as_str()],
            |r| r.get(0),
        )?)
    }

    /// Forget a finished run (its run directory stays on disk); refused while it is live.
    pub fn delete(&self, id: i64) -> Result<(), RegistryError> {
        let run = self.get(id)?;
        if !run.state.is_final() {
            return Err(RegistryError::Live {
                id,
                state: run.state,
            });
        }
        self.conn.execute("DELETE FROM runs WHERE id = ?1", [id])?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn registry() -> (tempfile::TempDir, PathBuf, Registry) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("registry.db");
        let r = Registry::open(&path).unwrap();
        (dir, path, r)
    }

    #[test]
    fn runs_move_through_their_states_and_nothing_else() {
        let (_d, _p, r) = registry();
        let run = r.create_run("nav", "seed = 1", "/tmp/out").unwrap();
        assert_eq!((run.state, run.epoch, run.layer), (RunState::Pending, 0, 1));
        r.set_state(run.id, RunState::Running, None).unwrap();
        let err = r
            .set_state(run.id, RunState::Pending, None)
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            format!("run {} is RUNNING; it cannot become PENDING", run.id)
        );
        assert!(matches!(
            r.delete(run.id),
            Err(RegistryError::Live {
                state: RunState::Running,
                ..
            })
        ));
        r.set_state(run.id, RunState::Failed, Some("learner exited 1"))
            .unwrap();
        let failed = r.get(run.id).unwrap();
        assert_eq!(
            (failed.state, failed.reason.as_deref()),
            (RunState::Failed, Some("learner exited 1"))
        );
        assert!(
            r.set_state(run.id, RunState::Running, None).is_err(),
            "final states are final"
        );
        let kinds: Vec<String> = r
            .events(run.id, 0)
            .unwrap()
            .into_iter()
            .map(|(_, e)| e.detail)
            .collect();
        assert_eq!(
            kinds,
            vec!["PENDING", "RUNNING", "FAILED: learner exited 1"]
        );
        r.delete(run.id).unwrap();
        assert!(matches!(r.get(run.id), Err(RegistryError::NotFound(_))));
        assert!(matches!(
            r.set_state(99, RunState::Running, None),
            Err(RegistryError::NotFound(99))
        ));
    }

    #[test]
    fn a_deleted_runs_id_is_never_handed_out_again() {
        let (_d, path, r) = registry();
        let a = r.create_run("a", "", "/a").unwrap();
        let b = r.create_run("b", "", "/b").unwrap();
        for id in [a.id, b.id] {
            r.set_state(id, RunState::Failed, Some("x")).unwrap();
            r.delete(id).unwrap();
        }
        let c = r.create_run("c", "", "/c").unwrap();
        assert_eq!((a.id, b.id, c.id), (1, 2, 3));
        r.reserve_ids_through(10).unwrap();
        r.reserve_ids_through(4).unwrap();
        drop(r);
        let r = Registry::open(&path).unwrap();
        assert_eq!(r.create_run("d", "", "/d").unwrap().id, 11);
        assert!(
            r.events(c.id, 0).unwrap().len() == 1,
            "c's events are its own"
        );
    }

    #[test]
    fn frozen_layers_and_layer_changes_are_kept() {
        let (_d, path, r) = registry();
        let run = r.create_run("h", "", "/h").unwrap();
        r.record_checkpoint(run.id, 1, 4, "/h/layer-1/checkpoints/epoch-000004")
            .unwrap();
        // Checksums use all 64 bits; SQLite integers are signed.
        let f = Frozen {
            layer: 1,
            path: "/h/frozen/layer-1.safetensors".into(),
            checksum: u64::MAX - 5,
            bytes: 71360,
            version: 4,
            summary: "{\"layer\": 1}".into(),
        };
        r.register_frozen(run.id, &f).unwrap();
        r.set_layer(run.id, 2).unwrap();
        assert_eq!(
            r.last_checkpoint_of(run.id, 2).unwrap(),
            None,
            "layer 2 has no checkpoint of its own yet"
        );
        assert_eq!(
            r.last_checkpoint_of(run.id, 1).unwrap().map(|c| c.epoch),
            Some(4)
        );
        drop(r);
        let r = Registry::open(&path).unwrap();
        assert_eq!(r.frozen(run.id).unwrap(), vec![f]);
        assert_eq!(
            (r.get(run.id).unwrap().layer, r.get(run.id).unwrap().epoch),
            (2, 0)
        );
        assert!(r.frozen(run.id + 1).unwrap().is_empty());
    }

    #[test]
    fn progress_checkpoints_and_members_are_kept_and_survive_a_reopen() {
        let (_d, path, r) = registry();
        let a = r.create_run("a", "", "/a").unwrap();
        let b = r.create_run("b", "", "/b").unwrap();
        r.set_state(b.id, RunState::Running, None).unwrap();
        r.record_progress(b.id, 1, 7, 7000, "{\"log_q\": -3.5}")
            .unwrap();
        r.record_checkpoint(b.id, 1, 5, "/b/checkpoints/epoch-000005")
            .unwrap();
        r.record_checkpoint(b.id, 1, 6, "/b/checkpoints/epoch-000006")
            .unwrap();
        r.join(b.id, Role::Learner, 0, 100, "t0").unwrap();
        r.join(b.id, Role::Actor, 0, 101, "t").unwrap();
        r.join(b.id, Role::Actor, 1, 102, "t").unwrap();
        r.leave(b.id, Role::Actor, 0, "killed by signal 9").unwrap();
        r.join(b.id, Role::Actor, 0, 103, "t").unwrap();
        drop(r);

        let r = Registry::open(&path).unwrap();
        assert_eq!(r.schema_version().unwrap(), MIGRATIONS.len() as i64);
        assert_eq!(
            r.list(&[])
                .unwrap()
                .iter()
                .map(|x| x.id)
                .collect::<Vec<_>>(),
            vec![a.id, b.id]
        );
        assert_eq!(r.list(&[RunState::Running]).unwrap().len(), 1);
        let run = r.get(b.id).unwrap();
        assert_eq!(
            (run.epoch, run.env_steps, run.metrics.as_deref()),
            (7, 7000, Some("{\"log_q\": -3.5}"))
        );
        assert_eq!(r.last_checkpoint(b.id).unwrap().unwrap().epoch, 6);
        assert_eq!(r.last_checkpoint(a.id).unwrap(), None);
        let pids: Vec<(Role, u32, u32)> = r
            .members(b.id)
            .unwrap()
            .into_iter()
            .map(|m| (m.role, m.slot, m.pid))
            .collect();
        assert_eq!(
            pids,
            vec![
                (Role::Actor, 0, 103),
                (Role::Actor, 1, 102),
                (Role::Learner, 0, 100)
            ]
        );
        let events = r.events(b.id, 0).unwrap();
        assert!(
            events
                .iter()
                .any(|(_, e)| e.detail == "actor 0: killed by signal 9")
        );
        let after = events[2].0;
        assert_eq!(r.events(b.id, after).unwrap().len(), events.len() - 3);
    }

    #[test]
    fn commits_reach_the_database_file_while_the_registry_stays_open() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("registry.db");
        let r = Registry::open(&path).unwrap();
        let run = r.create_run("kept", "", "/o").unwrap();
        // The database file alone (without its write-ahead log) holds the run once the
        // checkpointer has run: requests commit to the log, the checkpointer moves it over.
        let copy = dir.path().join("copy.db");
        let start = std::time::Instant::now();
        let found = loop {
            std::fs::copy(&path, &copy).unwrap();
            let conn = Connection::open(&copy).unwrap();
            let found: Option<String> = conn
                .query_row("SELECT name FROM runs WHERE id = ?1", [run.id], |row| {
                    row.get(0)
                })
                .optional()
                .unwrap_or(None);
            drop(conn);
            if found.is_some() || start.elapsed() > CHECKPOINT_EVERY * 10 {
                break found;
            }
            std::thread::sleep(CHECKPOINT_EVERY / 4);
        };
        assert_eq!(found.as_deref(), Some("kept"));
        drop(r);
    }

    #[test]
    fn an_older_schema_is_migrated_and_a_foreign_file_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.db");
        {
            // A registry written by a strata that knew only the first migration.
            let conn = Connection::open(&path).unwrap();
            conn.execute_batch(MIGRATIONS[0]).unwrap();
            conn.pragma_update(None, "user_version", 1).unwrap();
            conn.execute("INSERT INTO runs (name, config, state, out_dir, created_at, updated_at) VALUES ('old', '', 'STOPPED', '/o', 0, 0)", []).unwrap();
        }
        let r = Registry::open(&path).unwrap();
        assert_eq!(r.schema_version().unwrap(), MIGRATIONS.len() as i64);
        let old = &r.list(&[]).unwrap()[0];
        assert_eq!(
            (old.name.as_str(), old.state, old.layer, old.epoch),
            ("old", RunState::Stopped, 1, 0)
        );
        drop(r);

        let newer = Connection::open(&path).unwrap();
        newer.pragma_update(None, "user_version", 99).unwrap();
        drop(newer);
        assert!(matches!(
            Registry::open(&path),
            Err(RegistryError::TooNew { found: 99, .. })
        ));

        let junk = dir.path().join("junk.db");
        std::fs::write(&junk, vec![0x5a; 4096]).unwrap();
        let err = Registry::open(&junk).err().unwrap().to_string();
        assert!(err.contains("junk.db"), "{err}");
        assert_eq!(
            std::fs::read(&junk).unwrap(),
            vec![0x5a; 4096],
            "a foreign file is left as it was"
        );
    }

    #[test]
    fn metrics_an_older_strata_wrote_as_floats_read_back_as_counts() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v3.db");
        let m = strata_core::EpochMetrics {
            epoch: 15,
            env_steps: 15_000,
            sac_steps: 1920,
            policy_version: 15,
            coverage: Some(42),
            log_q: -1.5,
            ..Default::default()
        };
        // As that strata stored a row: every number a float.
        let mut row = serde_json::to_value(&m).unwrap();
        for v in row.as_object_mut().unwrap().values_mut() {
            if let Some(x) = v.as_f64() {
                *v = serde_json::Value::from(x + 0.0);
            }
        }
        let text = row.to_string();
        assert!(text.contains("\"epoch\":15.0"), "{text}");
        {
            let conn = Connection::open(&path).unwrap();
            for sql in &MIGRATIONS[..3] {
                conn.execute_batch(sql).unwrap();
            }
            conn.pragma_update(None, "user_version", 3).unwrap();
            conn.execute(
                "INSERT INTO runs (name, config, state, out_dir, created_at, updated_at, metrics)
                 VALUES ('old', '', 'SUCCEEDED', '/o', 0, 0, ?1)",
                [&text],
            )
            .unwrap();
        }
        let r = Registry::open(&path).unwrap();
        let stored = r.list(&[]).unwrap()[0].metrics.clone().unwrap();
        assert_eq!(
            serde_json::from_str::<strata_core::EpochMetrics>(&stored).unwrap(),
            m
        );
    }
}
