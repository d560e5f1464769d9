//! The API's messages as JSON: what `strata run ... --json` prints and the coordinator's
//! HTTP API serves, written in one place so that the two agree.

use crate::convert::short_name;
use crate::v1::{self, RunState};
use serde_json::{Value, json};
use strata_core::{EpochMetrics, LayerSummary, Summary};

/// `RUNNING`, as listings show states.
pub fn state_name(state: i32) -> String {
    RunState::try_from(state)
        .map(|s| short_name(s.as_str_name(), "RUN_STATE_").to_uppercase())
        .unwrap_or_else(|_| "UNKNOWN".into())
}

/// `learner`, as listings show roles.
pub fn role_name(role: i32) -> String {
    v1::Role::try_from(role)
        .map(|r| short_name(r.as_str_name(), "ROLE_"))
        .unwrap_or_else(|_| "unknown".into())
}

/// A typed message as the JSON its core type serialises to (`null` when absent).
pub fn to_json<T: serde::Serialize>(value: Option<T>) -> Value {
    value
        .and_then(|v| serde_json::to_value(v).ok())
        .unwrap_or(Value::Null)
}

/// A run as `strata run status --json` prints it and the dashboard's JSON API serves it.
pub fn run_json(run: &v1::Run) -> Value {
    let frozen: Vec<Value> = run
        .frozen
        .iter()
        .map(|f| {
            json!({
                "layer": f.layer,
                "checksum": format!("{:016x}", f.checksum),
                "bytes": f.bytes,
                "version": f.version,
                "summary": to_json(f.summary.as_ref().map(LayerSummary::from)),
            })
        })
        .collect();
    let members: Vec<Value> = run
        .members
        .iter()
        .map(|m| {
            json!({
                "role": role_name(m.role), "slot": m.slot, "pid": m.pid, "host": m.host,
                "transport": m.transport, "batches": m.batches, "batches_sent": m.batches_sent,
            })
        })
        .collect();
    let environment = v1::EnvironmentKind::try_from(run.environment)
        .map(|k| short_name(k.as_str_name(), "ENVIRONMENT_KIND_"))
        .unwrap_or_default();
    json!({
        "id": run.id,
        "name": run.name,
        "state": state_name(run.state),
        "reason": run.reason,
        "out_dir": run.out_dir,
        "environment": environment,
        "layer": run.layer,
        "layers": run.layers,
        "frozen": frozen,
        "epoch": run.epoch,
        "epochs": run.epochs,
        "env_steps": run.env_steps,
        "env_steps_per_s": run.env_steps_per_s,
        "updates_per_s": run.updates_per_s,
        "policy_lag": run.policy_lag,
        "learner_restarts": run.learner_restarts,
        "members": members,
        "last_checkpoint": run.last_checkpoint,
        "metrics": to_json(run.metrics.as_ref().map(EpochMetrics::from)),
        "summary": to_json(run.summary.as_ref().map(Summary::from)),
        "created_at": run.create_time.map_or(0, |t| t.seconds),
        "updated_at": run.update_time.map_or(0, |t| t.seconds),
    })
}
