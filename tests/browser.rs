//! The dashboard in a real browser (headless Chromium over WebDriver): a run started from
//! the page, its curves growing while it runs, stopped from the page; and the page with a
//! run of 10,000 epochs of metrics, timed. Screenshots go to target/browser-screenshots/.

mod common;

use common::Coordinator;
use common::http;
use common::webdriver::Browser;
use std::path::PathBuf;
use strata_core::EpochMetrics;

const STRATA: &str = env!("CARGO_BIN_EXE_strata");

fn screenshots() -> PathBuf {
    let dir = common::repo().join("target/browser-screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The most points any curve of the run page holds.
const POINTS: &str = "return Math.max(0, ...[...document.querySelectorAll('svg.plot path[data-points]')]\
                      .map(p => Number(p.dataset.points)));";

#[test]
fn a_run_started_from_the_page_draws_growing_curves_and_stops_from_the_page() {
    let data = tempfile::tempdir().unwrap();
    let c = Coordinator::start_with(
        STRATA,
        data.path(),
        "127.0.0.1:0",
        &["--http", "127.0.0.1:0"],
    );
    let addr = c.http.clone().unwrap();
    let browser = Browser::start();
    browser.goto(&format!("http://{addr}/#/"));
    browser.wait_for(
        "the default config in the start form",
        60,
        "return document.querySelector('#run-config').value.includes('[sac]');",
    );
    browser.type_into("#run-name", "from-the-page");
    browser.type_into("#run-overrides", "train.epochs=1000\ncheckpoint.every=1");
    browser.click("#start-run");
    let hash = browser.wait_for(
        "the new run's page",
        60,
        "return /^#\\/runs\\/\\d+$/.test(location.hash) && location.hash;",
    );
    let id: u64 = hash
        .as_str()
        .unwrap()
        .rsplit('/')
        .next()
        .unwrap()
        .parse()
        .unwrap();

    // The curves appear, then grow as epochs come in over the event stream.
    let first = browser
        .wait_for(
            "a curve",
            300,
            &format!("const n = (() => {{ {POINTS} }})(); return n >= 2 && n;"),
        )
        .as_u64()
        .unwrap();
    let grown = browser
        .wait_for(
            "the curves growing",
            300,
            &format!("const n = (() => {{ {POINTS} }})(); return n > {first} && n;"),
        )
        .as_u64()
        .unwrap();
    assert!(grown > first);
    let shot = browser.screenshot();
    assert!(shot.starts_with(b"\x89PNG"));
    std::fs::write(screenshots().join("run-page.png"), &shot).unwrap();

    browser.click("#stop-run");
    browser.wait_for(
        "the state STOPPED",
        120,
        "const s = document.querySelector('h2 .state'); return s && s.textContent === 'STOPPED';",
    );
    let run = http::get(&addr, &format!("/api/runs/{id}")).json();
    assert_eq!(run["run"]["state"], "STOPPED", "{}", run["run"]);
    assert_eq!(run["run"]["name"], "from-the-page");

    // The same page with 10,000 epochs of metrics: it loads and draws without stalling.
    let csv = common::run_dir(&c.data, &run["run"]).layer(1, 1).metrics();
    let mut text = EpochMetrics::csv_header() + "\n";
    for epoch in 1..=10_000usize {
        let m = EpochMetrics {
            epoch,
            env_steps: epoch as u64 * 1000,
            log_q: -(1.0 + (epoch as f64 / 300.0).sin()) / (1.0 + epoch as f64 / 1000.0),
            intrinsic_reward: epoch as f64 / 10_000.0,
            alpha: 0.1,
            coverage: (epoch % 10 == 0).then_some(epoch / 100),
            time_epoch: 0.5,
            ..Default::default()
        };
        text += &(m.to_csv_row() + "\n");
    }
    std::fs::write(&csv, text).unwrap();
    // A new document (the query differs), so that the page's clock starts at its load.
    browser.goto(&format!("http://{addr}/?again#/runs/{id}"));
    let loaded = browser
        .wait_for(
            "10,000 epochs drawn",
            60,
            &format!(
                "const n = (() => {{ {POINTS} }})(); const ms = document.querySelector('[data-draw-ms]'); \
                 return n === 10000 && ms && {{draw_ms: Number(ms.dataset.drawMs), since_load_ms: performance.now()}};"
            ),
        );
    let draw_ms = loaded["draw_ms"].as_f64().unwrap();
    let since_load = loaded["since_load_ms"].as_f64().unwrap();
    eprintln!("10,000 epochs: drawn in {draw_ms:.0} ms, {since_load:.0} ms after the page loaded");
    assert!(draw_ms < 2000.0, "drawing 10,000 epochs took {draw_ms} ms");
    assert!(since_load < 15_000.0, "the page took {since_load} ms");
    // Responsive afterwards: a script runs at once.
    let t = std::time::Instant::now();
    browser.eval("return 1;");
    assert!(t.elapsed().as_secs_f64() < 2.0);
    std::fs::write(
        screenshots().join("run-page-10000-epochs.png"),
        browser.screenshot(),
    )
    .unwrap();
}
