//! What every strata binary does first, shared by `strata` and the process binaries
//! (which include this file).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// One gemm thread (on 2 cores a second one made these small MLPs slower) and tracing to
/// stderr, filtered by `STRATA_LOG` (default `warn`).
pub fn init() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called first thing in main, before any thread is started.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("STRATA_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// A flag that SIGTERM and Ctrl-C set: the process finishes what it is doing and stops.
#[allow(dead_code)] // not every binary that includes this file stops this way
pub fn stop_on_signal() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .map_err(|e| anyhow::anyhow!("installing the SIGTERM handler: {e}"))?;
    Ok(stop)
}

/// A run process the coordinator launched: what it was assigned, and its heartbeats,
/// which last as long as this value.
#[allow(dead_code)]
pub struct Member {
    pub assignment: strata_proto::v1::Assignment,
    pub heartbeats: strata_proto::member::Heartbeats,
}

/// Register with the coordinator that launched this process and start the heartbeats;
/// `stop` (set by a signal) ends a registration that waits, and is set if the coordinator
/// no longer knows the process.
#[allow(dead_code)]
pub fn join(
    url: &str,
    run_id: i64,
    role: &str,
    slot: u32,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<Member> {
    let who = strata_proto::v1::HeartbeatRequest {
        run_id,
        role: role.into(),
        slot,
        pid: std::process::id(),
        progress: None,
    };
    let assignment =
        strata_proto::member::register(url, &who, std::time::Duration::from_secs(30), stop)?;
    let heartbeats = strata_proto::member::Heartbeats::start(url.to_string(), who, stop.clone())?;
    Ok(Member {
        assignment,
        heartbeats,
    })
}

/// Completes on Ctrl-C or SIGTERM (for the servers, which stop in order themselves).
#[allow(dead_code)]
pub async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending().await } } => {}
    }
}
