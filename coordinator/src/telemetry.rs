//! What the coordinator counts for Prometheus (`GET /metrics` on the dashboard's port): RPCs
//! by method and status code with latency histograms, dashboard requests, missed heartbeats
//! and process restarts. Runs by state and each run's rates are read from the registry when
//! the page is rendered ([`crate::http`]); everything else is counted here as it happens.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

/// Upper bounds (seconds) of the RPC latency histogram's buckets.
const BUCKETS: [f64; 12] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0,
];
/// Distinct label values kept per counter; anything past them is counted as `other`, so
/// that callers sending made-up method names cannot grow the page without bound.
const MAX_LABELS: usize = 64;

#[derive(Default)]
struct Histogram {
    /// Observations at or below each of [`BUCKETS`] (not cumulative).
    buckets: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

impl Histogram {
    fn observe(&mut self, seconds: f64) {
        if let Some(i) = BUCKETS.iter().position(|&b| seconds <= b) {
            self.buckets[i] += 1;
        }
        self.count += 1;
        self.sum += seconds;
    }
}

#[derive(Default)]
struct Counts {
    /// (method, code) -> calls.
    rpcs: BTreeMap<(String, String), u64>,
    /// method -> latency until the response's headers.
    latency: BTreeMap<String, Histogram>,
    /// (route, HTTP status) -> dashboard requests.
    http: BTreeMap<(String, u16), u64>,
    heartbeats_missed: u64,
    /// role -> processes started again after they ended.
    restarts: BTreeMap<String, u64>,
}

/// The coordinator's counters; shared by the gRPC layer, the run follower and the dashboard.
#[derive(Default)]
pub struct Telemetry {
    counts: Mutex<Counts>,
}

/// A label value, or `other` once `map` holds [`MAX_LABELS`] others.
fn bounded<K: Ord, V>(map: &BTreeMap<K, V>, key: K, other: K) -> K {
    if map.contains_key(&key) || map.len() < MAX_LABELS {
        key
    } else {
        other
    }
}

impl Telemetry {
    fn counts(&self) -> std::sync::MutexGuard<'_, Counts> {
        self.counts.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// One RPC to `method` (`/strata.v1.Runs/StartRun`) answered `code` after `took`.
    pub fn rpc(&self, method: &str, code: &str, took: Duration) {
        let mut c = self.counts();
        let key = bounded(
            &c.rpcs,
            (method.to_string(), code.to_string()),
            ("other".into(), code.to_string()),
        );
        *c.rpcs.entry(key).or_default() += 1;
        let key = bounded(&c.latency, method.to_string(), "other".into());
        c.latency
            .entry(key)
            .or_default()
            .observe(took.as_secs_f64());
    }

    /// One dashboard request to `route` (the pattern, not the path) answered `status`.
    pub fn http(&self, route: &str, status: u16) {
        let mut c = self.counts();
        let key = bounded(
            &c.http,
            (route.to_string(), status),
            ("other".into(), status),
        );
        *c.http.entry(key).or_default() += 1;
    }

    /// A run process was killed for sending no heartbeat in time.
    pub fn heartbeat_missed(&self) {
        self.counts().heartbeats_missed += 1;
    }

    /// A run process (`learner`, `actor`) is started again after it ended.
    pub fn restart(&self, role: &str) {
        *self.counts().restarts.entry(role.to_string()).or_default() += 1;
    }

    /// The counters in Prometheus's text format (version 0.0.4), after `gauges` (the
    /// registry's: runs by state and per-run rates, already rendered).
    pub fn render(&self, gauges: &str) -> String {
        let c = self.counts();
        let mut out = String::from(gauges);
        let _ = writeln!(
            out,
            "# HELP strata_rpc_requests_total gRPC calls by method and status code.\n# TYPE \
             strata_rpc_requests_total counter"
        );
        for ((method, code), n) in &c.rpcs {
            let _ = writeln!(
                out,
                "strata_rpc_requests_total{{method=\"{}\",code=\"{}\"}} {n}",
                escape(method),
                escape(code)
            );
        }
        let _ = writeln!(
            out,
            "# HELP strata_rpc_duration_seconds gRPC latency until the response's headers \
             (a stream: until it opened).\n# TYPE strata_rpc_duration_seconds histogram"
        );
        for (method, h) in &c.latency {
            let method = escape(method);
            let mut below = 0;
            for (bound, n) in BUCKETS.iter().zip(h.buckets) {
                below += n;
                let _ = writeln!(
                    out,
                    "strata_rpc_duration_seconds_bucket{{method=\"{method}\",le=\"{bound}\"}} \
                     {below}"
                );
            }
            let _ = writeln!(
                out,
                "strata_rpc_duration_seconds_bucket{{method=\"{method}\",le=\"+Inf\"}} {}\n\
                 strata_rpc_duration_seconds_sum{{method=\"{method}\"}} {}\n\
                 strata_rpc_duration_seconds_count{{method=\"{method}\"}} {}",
                h.count, h.sum, h.count
            );
        }
        let _ = writeln!(
            out,
            "# HELP strata_http_requests_total Dashboard requests by route and status.\n# \
             TYPE strata_http_requests_total counter"
        );
        for ((route, status), n) in &c.http {
            let _ = writeln!(
                out,
                "strata_http_requests_total{{route=\"{}\",status=\"{status}\"}} {n}",
                escape(route)
            );
        }
        let _ = writeln!(
            out,
            "# HELP strata_heartbeats_missed_total Run processes killed for a missed \
             heartbeat.\n# TYPE strata_heartbeats_missed_total counter\n\
             strata_heartbeats_missed_total {}",
            c.heartbeats_missed
        );
        let _ = writeln!(
            out,
            "# HELP strata_process_restarts_total Run processes started again after they \
             ended, by role.\n# TYPE strata_process_restarts_total counter"
        );
        for role in ["learner", "actor"] {
            let n = c.restarts.get(role).copied().unwrap_or(0);
            let _ = writeln!(out, "strata_process_restarts_total{{role=\"{role}\"}} {n}");
        }
        out
    }
}

/// A label value as the text format writes it.
pub fn escape(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The gRPC status code's canonical name (`NOT_FOUND`) of a `grpc-status` value.
fn code_name(status: Option<&[u8]>) -> String {
    let code = status
        .and_then(|s| std::str::from_utf8(s).ok())
        .and_then(|s| s.parse::<i32>().ok())
        .map_or(tonic::Code::Ok, tonic::Code::from_i32);
    let camel = format!("{code:?}");
    let mut name = String::new();
    for (i, ch) in camel.chars().enumerate() {
        if ch.is_uppercase() && i > 0 {
            name.push('_');
        }
        name.push(ch.to_ascii_uppercase());
    }
    name
}

/// A tower layer for the gRPC server: counts every call with [`Telemetry::rpc`]. A call that
/// fails carries its status in the response's headers (tonic answers errors trailers-only);
/// one without counts as OK.
#[derive(Clone)]
pub struct RpcMetricsLayer(pub std::sync::Arc<Telemetry>);

impl<S> tower::Layer<S> for RpcMetricsLayer {
    type Service = RpcMetrics<S>;

    fn layer(&self, inner: S) -> Self::Service {
        RpcMetrics {
            inner,
            telemetry: self.0.clone(),
        }
    }
}

#[derive(Clone)]
pub struct RpcMetrics<S> {
    inner: S,
    telemetry: std::sync::Arc<Telemetry>,
}

impl<S, B, R> tower::Service<http::Request<B>> for RpcMetrics<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<R>>,
    S::Future: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = std::pin::Pin<
        Box<dyn std::future::Future<Output = Result<Self::Response, Self::Error>> + Send>,
    >;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        let method = request.uri().path().to_string();
        let telemetry = self.telemetry.clone();
        let start = Instant::now();
        let answer = self.inner.call(request);
        Box::pin(async move {
            let response = answer.await;
            let code = match &response {
                Ok(r) => code_name(r.headers().get("grpc-status").map(|v| v.as_bytes())),
                Err(_) => "INTERNAL".into(),
            };
            telemetry.rpc(&method, &code, start.elapsed());
            response
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_codes_get_their_canonical_names() {
        assert_eq!(code_name(None), "OK");
        assert_eq!(code_name(Some(b"5")), "NOT_FOUND");
        assert_eq!(code_name(Some(b"3")), "INVALID_ARGUMENT");
        assert_eq!(code_name(Some(b"16")), "UNAUTHENTICATED");
        assert_eq!(code_name(Some(b"junk")), "OK");
    }

    #[test]
    fn made_up_methods_fold_into_other_past_the_label_limit() {
        let t = Telemetry::default();
        for i in 0..MAX_LABELS + 10 {
            t.rpc(
                &format!("/x.Y/M{i}"),
                "UNIMPLEMENTED",
                Duration::from_millis(1),
            );
        }
        let page = t.render("");
        let series = page
            .lines()
            .filter(|l| l.starts_with("strata_rpc_requests_total{"))
            .count();
        assert_eq!(series, MAX_LABELS + 1, "{page}");
        assert!(
            page.contains("strata_rpc_requests_total{method=\"other\",code=\"UNIMPLEMENTED\"} 10")
        );
        assert!(page.contains("strata_rpc_duration_seconds_count{method=\"other\"} 10"));
    }

    #[test]
    fn histogram_buckets_are_cumulative() {
        let t = Telemetry::default();
        for ms in [0.1, 3.0, 3.0, 2000.0, 9000.0] {
            t.rpc("/a.B/C", "OK", Duration::from_secs_f64(ms / 1000.0));
        }
        let page = t.render("");
        let bucket = |le: &str| {
            let prefix =
                format!("strata_rpc_duration_seconds_bucket{{method=\"/a.B/C\",le=\"{le}\"}} ");
            page.lines()
                .find_map(|l| l.strip_prefix(prefix.as_str()))
                .and_then(|v| v.parse::<u64>().ok())
        };
        assert_eq!(bucket("0.0005"), Some(1));
        assert_eq!(bucket("0.005"), Some(3));
        assert_eq!(bucket("1"), Some(3));
        assert_eq!(bucket("5"), Some(4));
        assert_eq!(bucket("+Inf"), Some(5));
    }
}
