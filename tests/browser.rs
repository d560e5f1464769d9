//! The dashboard in a real browser (headless Chromium over WebDriver): a run started from
//! the page, its curves growing while it runs, stopped from the page; the page with a run of
//! 1,000 and of 10,000 epochs of metrics, timed against each other; the skill explorer drawing a frozen skill's path, as
//! `strata eval rollout` gives it. Screenshots go to target/browser-screenshots/.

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

/// A coordinator with the dashboard on a free port, and the dashboard's address.
fn dashboard() -> (tempfile::TempDir, Coordinator, String) {
    let data = tempfile::tempdir().unwrap();
    let c = Coordinator::start_with(
        STRATA,
        data.path(),
        "127.0.0.1:0",
        &["--http", "127.0.0.1:0"],
    );
    let addr = c.http.clone().unwrap();
    (data, c, addr)
}

/// The most points any curve of the run page holds.
const POINTS: &str = "return Math.max(0, ...[...document.querySelectorAll('svg.plot path[data-points]')]\
                      .map(p => Number(p.dataset.points)));";

#[test]
fn a_run_started_from_the_page_draws_growing_curves_and_stops_from_the_page() {
    let (_data, c, addr) = dashboard();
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

    // The same page with 1,000 and then 10,000 epochs of metrics, timed in the same browser
    // one after the other (a loaded machine slows both): ten times the epochs cost at most
    // ten times the drawing and the loading, no worse than linear. On 2 cores busy with three
    // training runs: drawn in 22 and 115 ms, loaded in 371 and 1174 ms.
    let csv = common::run_dir(&c.data, &run["run"]).layer(1, 1).metrics();
    let drawn = |epochs: usize| -> (f64, f64) {
        let mut text = EpochMetrics::csv_header() + "\n";
        for epoch in 1..=epochs {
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
        browser.goto(&format!("http://{addr}/?epochs={epochs}#/runs/{id}"));
        let loaded = browser.wait_for(
            &format!("{epochs} epochs drawn"),
            60,
            &format!(
                "const n = (() => {{ {POINTS} }})(); const ms = document.querySelector('[data-draw-ms]'); \
                 return n === {epochs} && ms && {{draw_ms: Number(ms.dataset.drawMs), since_load_ms: performance.now()}};"
            ),
        );
        let draw_ms = loaded["draw_ms"].as_f64().unwrap();
        let since_load = loaded["since_load_ms"].as_f64().unwrap();
        eprintln!(
            "{epochs} epochs: drawn in {draw_ms:.0} ms, {since_load:.0} ms after the page loaded"
        );
        (draw_ms, since_load)
    };
    let (small, small_load) = drawn(1_000);
    let (large, large_load) = drawn(10_000);
    assert!(
        large <= 10.0 * small.max(5.0),
        "10,000 epochs drew in {large} ms, 1,000 in {small} ms"
    );
    assert!(
        large_load <= 10.0 * small_load,
        "the page with 10,000 epochs loaded in {large_load} ms, with 1,000 in {small_load} ms"
    );
    // Responsive afterwards: a script runs (WebDriver's own timeout bounds the wait).
    assert_eq!(browser.eval("return 1;"), serde_json::json!(1));
    std::fs::write(
        screenshots().join("run-page-10000-epochs.png"),
        browser.screenshot(),
    )
    .unwrap();
}

/// The path the explorer drew last, as numbers.
const DRAWN: &str = "const p = document.querySelector('#skill-path path.latest'); \
                     return p && document.querySelector('#explore-out').dataset.state === 'done' \
                     && JSON.parse(p.dataset.path);";

#[test]
fn the_skill_explorer_draws_the_path_strata_eval_rolls_out() {
    let (_data, c, addr) = dashboard();
    let config = http::get(&addr, "/api/configs/default").text();
    let started = http::post_json(
        &addr,
        "/api/runs",
        &serde_json::json!({"name": "explore", "config_toml": config,
                            "overrides": ["train.epochs=3"], "actors": 1}),
    );
    assert_eq!(started.status, 201, "{}", started.text());
    let id = started.json()["id"].as_u64().unwrap();
    let t = std::time::Instant::now();
    let run = loop {
        let r = http::get(&addr, &format!("/api/runs/{id}")).json();
        if r["run"]["state"] == "SUCCEEDED" {
            break r;
        }
        assert!(t.elapsed().as_secs() < 300, "{}", r["run"]);
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
    let run_dir = common::run_dir(&c.data, &run["run"]);
    let eval_rollout = |z: &str| -> Vec<Vec<f64>> {
        let out = std::process::Command::new(STRATA)
            .args(["eval", "rollout", run_dir.root().to_str().unwrap()])
            .args(["--layer", "1", "--z", z, "--json"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        serde_json::from_value(v["path"].clone()).unwrap()
    };
    let same = |drawn: &serde_json::Value, expected: &[Vec<f64>]| {
        let drawn: Vec<Vec<f64>> = serde_json::from_value(drawn.clone()).unwrap();
        drawn.len() == expected.len()
            && drawn
                .iter()
                .flatten()
                .zip(expected.iter().flatten())
                .all(|(a, b)| (a - b).abs() < 1e-6)
    };

    let browser = Browser::start();
    browser.goto(&format!("http://{addr}/#/runs/{id}/explore"));
    browser.wait_for(
        "the explorer's sliders",
        60,
        "return document.querySelectorAll('#explore-sliders input[type=range]').length === 2;",
    );
    let mut last = serde_json::Value::Null;
    for z in ["0.8,-0.6", "-0.8,0.6"] {
        browser.type_into("#explore-z", z);
        browser.click("#explore-go");
        let drawn = browser.wait_for(
            &format!("the path of z = {z}"),
            60,
            &format!("const d = (() => {{ {DRAWN} }})(); return d && JSON.stringify(d) !== '{last}' && d;"),
        );
        let expected = eval_rollout(z);
        assert_eq!(expected.len(), 21, "20 steps from the start");
        assert!(
            same(&drawn, &expected),
            "z = {z}: drawn {drawn}, eval {expected:?}"
        );
        assert_ne!(drawn, last, "another z, another path");
        last = drawn;
    }
    std::fs::write(
        screenshots().join("skill-explorer.png"),
        browser.screenshot(),
    )
    .unwrap();
    assert_eq!(
        browser
            .eval("return document.querySelector('#explore-sliders input[data-dim=\"0\"]').value;"),
        "-0.8",
        "typing z moves its sliders"
    );
    // A slider moves z, and the rollout follows it.
    browser.eval(
        "const s = document.querySelector('#explore-sliders input[data-dim=\"1\"]'); \
         s.value = 1; s.dispatchEvent(new Event('input')); return true;",
    );
    assert_eq!(
        browser.eval("return document.querySelector('#explore-z').value;"),
        "-0.8,1"
    );

    // A link that names the skill rolls it out at once.
    browser.goto(&format!(
        "http://{addr}/?link#/runs/{id}/explore?layer=1&z=0.8,-0.6"
    ));
    let linked = browser.wait_for(
        "the linked skill's path",
        60,
        &format!("return (() => {{ {DRAWN} }})();"),
    );
    assert!(same(&linked, &eval_rollout("0.8,-0.6")), "{linked}");
    let last = linked;

    // A layer that is not there, a run that is not there: the page says so.
    browser.goto(&format!(
        "http://{addr}/?layer#/runs/{id}/explore?layer=3&z=0.8,-0.6"
    ));
    let said = browser.wait_for(
        "the missing layer named",
        30,
        "const e = document.querySelector('#explore-message .error'); return e && e.textContent;",
    );
    assert!(
        said.as_str()
            .unwrap()
            .contains("layer 3 is not a frozen layer"),
        "{said}"
    );
    browser.goto(&format!("http://{addr}/?run#/runs/999/explore"));
    let said = browser.wait_for(
        "the missing run named",
        30,
        "const e = document.querySelector('main .error'); return e && e.textContent;",
    );
    assert!(said.as_str().unwrap().contains("NOT_FOUND"), "{said}");
    browser.goto(&format!(
        "http://{addr}/?again#/runs/{id}/explore?layer=1&z=0.8,-0.6"
    ));
    browser.wait_for(
        "the linked skill again",
        60,
        &format!("return (() => {{ {DRAWN} }})();"),
    );

    // A malformed z: the page says what is wrong, and the drawn path stays.
    browser.type_into("#explore-z", "0.5,abc");
    browser.click("#explore-go");
    let said = browser.wait_for(
        "the error",
        30,
        "const e = document.querySelector('#explore-message .error'); return e && e.textContent;",
    );
    assert!(
        said.as_str()
            .unwrap()
            .contains("\"abc\" is not a finite number"),
        "{said}"
    );
    assert_eq!(
        browser.eval("return document.querySelector('#skill-path path.latest').dataset.path;"),
        serde_json::Value::String(last.to_string()),
        "the last path stays drawn"
    );
}
