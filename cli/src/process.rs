//! What every strata binary does first, and how the run processes join their coordinator.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use strata_core::exit_code;
use strata_proto::member::{Heartbeats, register};
use strata_proto::v1;

/// The environment variables every strata binary reads, for `--help`.
pub const ENVIRONMENT: &str = "\
Environment:
  STRATA_LOG          tracing filter for stderr (default `warn`; `info` shows spans)
  STRATA_DEPS_DIR     where the MuJoCo library and model files are (default: the folder the
                      build fetched them into, `.deps`)
  RAYON_NUM_THREADS   matrix-product threads (default 1: on 2 cores a second one was slower)";

/// The exit codes, for `--help`.
pub const EXIT_CODES: &str = "\
Exit codes:
  0  finished
  1  failed (the error is on stderr)
  2  the command line was wrong
  3  stopped on request after a checkpoint: resumable";

/// One gemm thread (on 2 cores a second one made these small MLPs slower), fixed malloc
/// thresholds, and tracing to stderr, filtered by `STRATA_LOG` (default `warn`).
pub fn init() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called first thing in main, before any thread is started.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    pin_malloc_thresholds();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("STRATA_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// glibc's malloc moves its mmap and trim thresholds with the allocation history, so the
/// learner's speed depended on where its first buffers happened to land: candle's tensors of
/// 128 KiB and more were mapped and unmapped, or the heap's top trimmed and grown again, on
/// every SAC step or not (10-epoch page-fault counts of one binary varied from 263k to 488k;
/// two builds doing the same work differed by 9% in SAC time). Fixed thresholds keep every
/// tensor below 16 MiB on the heap and up to 64 MiB of it in reserve.
fn pin_malloc_thresholds() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets the allocator's parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 16 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 64 << 20);
    }
}

/// How a binary's work ended.
pub enum Ended {
    Finished,
    /// Stopped on request, resumable.
    Stopped,
}

/// The process's exit code for `result`, with an error printed the way anyhow chains it.
pub fn exit(result: anyhow::Result<Ended>) -> ExitCode {
    let code = match result {
        Ok(Ended::Finished) => exit_code::FINISHED,
        Ok(Ended::Stopped) => exit_code::STOPPED,
        Err(e) => {
            eprintln!("Error: {e:?}");
            exit_code::FAILED
        }
    };
    ExitCode::from(code as u8)
}

/// A flag that SIGTERM and Ctrl-C set: the process finishes what it is doing and stops.
pub fn stop_on_signal() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .map_err(|e| anyhow::anyhow!("installing the SIGTERM handler: {e}"))?;
    Ok(stop)
}

/// A run process the coordinator launched: what it was assigned, and its heartbeats,
/// which last as long as this value.
pub struct Member {
    pub assignment: v1::Assignment,
    pub heartbeats: Heartbeats,
    who: v1::RegisterRequest,
}

impl Member {
    /// A `Members/FetchWeights` request of layer `layer`'s weights, from this process.
    pub fn weights_request(&self, layer: u32, frozen: bool) -> v1::FetchWeightsRequest {
        let w = &self.who;
        v1::FetchWeightsRequest {
            run_id: w.run_id,
            layer,
            frozen,
            token: w.token.clone(),
            role: w.role,
            slot: w.slot,
            pid: w.pid,
        }
    }
}

/// Register with the coordinator that launched this process and start the heartbeats;
/// `stop` (set by a signal) ends a registration that waits, and is set if the coordinator
/// no longer knows the process.
pub fn join(
    url: &str,
    run_id: i64,
    role: v1::Role,
    slot: u32,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<Member> {
    let pid = std::process::id();
    let token = strata_proto::member::token_from_env();
    let who = v1::RegisterRequest {
        run_id,
        role: role as i32,
        slot,
        pid,
        token: token.clone(),
    };
    let assignment = register(url, &who, std::time::Duration::from_secs(30), stop)?;
    let beat = v1::HeartbeatRequest {
        run_id,
        role: role as i32,
        slot,
        pid,
        progress: None,
        token,
        ..Default::default()
    };
    let heartbeats = Heartbeats::start(url.to_string(), beat, stop.clone())?;
    Ok(Member {
        assignment,
        heartbeats,
        who,
    })
}

/// This host's name (a container's id), if it has one.
pub fn host_name() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
}

/// Completes on Ctrl-C or SIGTERM (for the servers, which stop in order themselves).
pub async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    let terminated = async {
        match term.as_mut() {
            Some(t) => {
                t.recv().await;
            }
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = terminated => {}
    }
}
