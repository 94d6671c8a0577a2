//! The dashboard in a real browser: headless Chromium (Debian's
//! `chromium`, or `$COSMA_CHROMIUM`) driven over the DevTools protocol by
//! chromiumoxide. Everything is checked from the rendered page (DOM text,
//! canvas pixels), not from the API.
//!
//! - [`the_dashboard_shows_runs_branches_the_part_and_alerts`]: the daemon
//!   on a generated campaign with a token; the token typed into the page;
//!   the runs and branches the overview and the component page show; the
//!   alert appearing once the first dented run finishes, linking to the
//!   component with that run selected and its most different patches
//!   outlined; the part drawn (a non-blank WebGL canvas whose pixels differ
//!   between the highest- and the lowest-scoring patch); no error in the
//!   console. Screenshots go to `$COSMA_DASHBOARD_SHOTS` (default: a
//!   directory under the system's temporary one, printed).
//! - [`the_dashboard_renders_16_and_1000_runs`]: a store filled directly
//!   with generated latents; prints how long the page took to draw the
//!   embedding and the run table (no time is asserted).
//!
//! Without a browser the tests print that they are skipped and why;
//! `COSMA_REQUIRE_BROWSER=1` (set by `.ci/run`) makes that a failure.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

mod common;

use chromiumoxide::browser::{Browser, BrowserConfig};
use chromiumoxide::cdp::browser_protocol::log::{EventEntryAdded, LogEntryLevel};
use chromiumoxide::cdp::js_protocol::runtime::{ConsoleApiCalledType, EventConsoleApiCalled, EventExceptionThrown};
use chromiumoxide::handler::viewport::Viewport;
use chromiumoxide::page::ScreenshotParams;
use chromiumoxide::Page;
use cosma::api::metrics::Counters;
use cosma::daemon::pipeline::Report;
use cosma::mesh::io::write_mesh;
use crash::{Campaign, CampaignSpec};
use futures_util::StreamExt;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const TOKEN: &str = "dashboard-s3cret";
const STEPS: usize = 8;

/// The browser, or why there is none.
fn chromium() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("COSMA_CHROMIUM") {
        let p = PathBuf::from(p);
        return if p.is_file() { Ok(p) } else { Err(format!("COSMA_CHROMIUM={} is not a file", p.display())) };
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        if let Some(p) = std::env::split_paths(&path).map(|d| d.join(name)).find(|p| p.is_file()) {
            return Ok(p);
        }
    }
    Err("no chromium on PATH (apt-get install -y chromium, or set COSMA_CHROMIUM)".into())
}

/// A headless Chromium with a fresh profile, and what its pages log as errors.
struct Chrome {
    browser: Browser,
    handler: tokio::task::JoinHandle<()>,
    _profile: tempfile::TempDir,
    errors: Arc<Mutex<Vec<String>>>,
}

impl Chrome {
    /// Starts the browser, or says why the test is skipped (None).
    async fn start(test: &str) -> Option<Chrome> {
        let exe = match chromium() {
            Ok(p) => p,
            Err(why) => {
                assert!(std::env::var_os("COSMA_REQUIRE_BROWSER").is_none_or(|v| v != "1"), "{test}: {why}");
                eprintln!("{test}: skipped: {why}");
                return None;
            }
        };
        let profile = tempfile::tempdir().unwrap();
        let config = BrowserConfig::builder()
            .chrome_executable(exe)
            .user_data_dir(profile.path())
            .no_sandbox()
            .viewport(Viewport { width: 1360, height: 1000, device_scale_factor: Some(1.0), ..Viewport::default() })
            .window_size(1360, 1000)
            // WebGL without a GPU, through SwiftShader (not --disable-gpu,
            // which turns WebGL off); no network beyond the test's daemon.
            .args([
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                "--disable-component-update",
                "--disable-quic",
                "--no-default-browser-check",
            ])
            .launch_timeout(Duration::from_secs(60))
            .request_timeout(Duration::from_secs(60))
            .build()
            .unwrap();
        let (browser, mut handler) = Browser::launch(config).await.expect("chromium starts");
        let handler = tokio::spawn(async move { while handler.next().await.is_some() {} });
        Some(Chrome { browser, handler, _profile: profile, errors: Arc::default() })
    }

    /// A new page whose console errors, uncaught exceptions and error log
    /// entries (failed loads among them) are collected, at `url`.
    async fn page(&self, url: &str) -> Page {
        let page = self.browser.new_page("about:blank").await.unwrap();
        page.enable_log().await.unwrap();
        let mut console = page.event_listener::<EventConsoleApiCalled>().await.unwrap();
        let mut thrown = page.event_listener::<EventExceptionThrown>().await.unwrap();
        let mut log = page.event_listener::<EventEntryAdded>().await.unwrap();
        let errors = self.errors.clone();
        tokio::spawn(async move {
            while let Some(e) = console.next().await {
                if matches!(e.r#type, ConsoleApiCalledType::Error | ConsoleApiCalledType::Assert) {
                    let args: Vec<String> = e
                        .args
                        .iter()
                        .map(|a| {
                            a.value
                                .as_ref()
                                .map(|v| v.to_string())
                                .or_else(|| a.description.clone())
                                .unwrap_or_default()
                        })
                        .collect();
                    errors.lock().unwrap().push(format!("console.error: {}", args.join(" ")));
                }
            }
        });
        let errors = self.errors.clone();
        tokio::spawn(async move {
            while let Some(e) = thrown.next().await {
                let d = &e.exception_details;
                let what = d.exception.as_ref().and_then(|x| x.description.clone()).unwrap_or_else(|| d.text.clone());
                errors.lock().unwrap().push(format!("exception: {what}"));
            }
        });
        let errors = self.errors.clone();
        tokio::spawn(async move {
            while let Some(e) = log.next().await {
                if e.entry.level == LogEntryLevel::Error {
                    errors.lock().unwrap().push(format!(
                        "log: {} {}",
                        e.entry.text,
                        e.entry.url.clone().unwrap_or_default()
                    ));
                }
            }
        });
        page.goto(url).await.unwrap();
        page
    }

    /// Waits until `expr` is true in `page`, failing with the page's text
    /// and the errors so far after `deadline`.
    async fn until(&self, page: &Page, what: &str, expr: &str, deadline: Duration) {
        let t = Instant::now();
        loop {
            if js(page, &format!("!!({expr})")).await == Value::Bool(true) {
                return;
            }
            if t.elapsed() > deadline {
                let text = js(page, "document.body.innerText").await;
                panic!(
                    "timed out waiting for {what} ({expr}); errors: {:#?}; the page shows:\n{}",
                    self.errors.lock().unwrap(),
                    text.as_str().unwrap_or_default()
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    async fn close(mut self) {
        let _ = self.browser.close().await;
        let _ = self.browser.wait().await;
        self.handler.abort();
    }
}

/// `expr` evaluated in the page, as JSON.
async fn js(page: &Page, expr: &str) -> Value {
    let r = page.evaluate(expr).await.unwrap_or_else(|e| panic!("{expr}: {e}"));
    r.value().cloned().unwrap_or(Value::Null)
}

/// The text of the first element matching `selector`.
async fn text(page: &Page, selector: &str) -> String {
    let v = js(page, &format!("document.querySelector({selector:?})?.textContent ?? null")).await;
    v.as_str().unwrap_or_else(|| panic!("no {selector} on the page")).to_string()
}

/// Where the screenshots go.
fn shots_dir() -> PathBuf {
    let dir = std::env::var_os("COSMA_DASHBOARD_SHOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("cosma-dashboard-shots"));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

async fn screenshot(page: &Page, name: &str) {
    let path = shots_dir().join(name);
    page.save_screenshot(ScreenshotParams::builder().build(), &path).await.unwrap();
    eprintln!("screenshot: {}", path.display());
}

/// Writes run `src_run` of `campaign` as `<root>/<name>/rail/step-NNN.obj`
/// with rename on close, then the run marker.
fn write_run(root: &Path, name: &str, campaign: &Campaign, src_run: usize) {
    common::write_steps(root, name, 0..STEPS, true, |step| campaign.mesh(src_run, 0, step));
}

fn finished(reports: &Mutex<Vec<Report>>) -> usize {
    reports.lock().unwrap().iter().filter(|x| matches!(x, Report::RunComplete { .. })).count()
}

/// The RGBA pixels of the part's WebGL canvas at the given canvas points
/// (its drawing buffer is preserved, so a 2D canvas can copy it), the
/// share of its pixels that differ from the clear colour, and how many
/// are the fuchsia of the outlines (no score colour is: the map has no
/// magenta).
async fn part_pixels(page: &Page, points: &[(f64, f64)]) -> (Vec<[u8; 4]>, f64, u64) {
    let pts = serde_json::to_string(points).unwrap();
    let v = js(
        page,
        &format!(
            "(() => {{
            const gl = window.cosma.part.canvas, c = document.createElement('canvas');
            c.width = gl.width; c.height = gl.height;
            const ctx = c.getContext('2d'); ctx.drawImage(gl, 0, 0);
            const all = ctx.getImageData(0, 0, c.width, c.height).data, clear = [0xee, 0xf1, 0xf5];
            let drawn = 0, outline = 0;
            for (let i = 0; i < all.length; i += 4) {{
                if (Math.abs(all[i] - clear[0]) + Math.abs(all[i + 1] - clear[1]) + Math.abs(all[i + 2] - clear[2]) > 6) drawn++;
                if (all[i] > 170 && all[i + 1] < 130 && all[i + 2] > 170) outline++;
            }}
            const sx = c.width / gl.clientWidth, sy = c.height / gl.clientHeight;
            const at = {pts}.map(([x, y]) => Array.from(ctx.getImageData(Math.round(x * sx), Math.round(y * sy), 1, 1).data));
            return {{ at, drawn: drawn / (all.length / 4), outline }};
        }})()"
        ),
    )
    .await;
    let at = v["at"].as_array().unwrap().iter().map(|p| {
        let p: Vec<u8> = p.as_array().unwrap().iter().map(|c| c.as_u64().unwrap() as u8).collect();
        [p[0], p[1], p[2], p[3]]
    });
    (at.collect(), v["drawn"].as_f64().unwrap(), v["outline"].as_u64().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_runs_branches_the_part_and_alerts() {
    let Some(chrome) = Chrome::start("the_dashboard_shows_runs_branches_the_part_and_alerts").await else { return };
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let spec = |branches| CampaignSpec { runs: 32, steps: STEPS, seed: 4, branches, vertices: 1500 };
    // Same seed, same mesh: the campaign without the instability and with
    // it; of the latter, runs that dent outward (branch 0 of the truth).
    let plain = Campaign::new(&spec(1)).unwrap();
    let dented = Campaign::new(&spec(2)).unwrap();
    const PLAIN: usize = 8;
    const DENTED: usize = 8;
    let outward: Vec<usize> = (PLAIN..32).filter(|&r| dented.runs()[r].branch["rail"] == 0).take(DENTED).collect();
    assert_eq!(outward.len(), DENTED, "the campaign has {DENTED} outward runs after the plain ones");
    for r in 0..PLAIN {
        write_run(&root, &format!("run-{r:02}"), &plain, r);
    }
    let cfg = common::daemon_config(&root, &store_path, "", "min_runs = 4", &format!("token = \"{TOKEN}\"\n"));
    let reports = Arc::new(Mutex::new(Vec::new()));
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let r2 = reports.clone();
    let service = std::thread::spawn(move || {
        cosma::daemon::service::serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| {
            r2.lock().unwrap().push(r.clone())
        })
        .unwrap()
    });
    common::wait_for(&reports, "the plain runs", Duration::from_secs(180), |r| {
        r.iter().filter(|x| matches!(x, Report::RunComplete { .. })).count() >= PLAIN
    });
    let address = common::api_address(&reports);

    // The page asks for the token before its first data request.
    let page = chrome.page(&format!("http://{address}/")).await;
    chrome.until(&page, "the token form", "!document.getElementById('login').hidden", Duration::from_secs(20)).await;
    page.find_element("#token").await.unwrap().click().await.unwrap().type_str(TOKEN).await.unwrap();
    page.find_element("#token").await.unwrap().press_key("Enter").await.unwrap();
    let token_in_url = js(&page, "location.href").await;
    assert!(!token_in_url.as_str().unwrap().contains(TOKEN), "{token_in_url}");

    // Overview: the component with its runs and branches.
    let row = "#components tr[data-component=\"rail\"]";
    chrome.until(
        &page,
        "the overview's rail row",
        &format!("document.querySelector('{row} .n-runs')?.textContent === '{PLAIN}' && document.querySelector('{row} .n-branches')?.textContent === '1'"),
        Duration::from_secs(30),
    )
    .await;
    assert_eq!(text(&page, &format!("{row} .n-finished")).await, PLAIN.to_string());
    assert_eq!(text(&page, &format!("{row} .n-failed")).await, "0");
    let tiles = text(&page, "#tiles").await;
    assert!(tiles.contains(&format!("{}timesteps stored", PLAIN * STEPS)), "{tiles}");
    assert!(text(&page, "#alerts").await.contains("no alert yet"));
    screenshot(&page, "overview.png").await;

    // The component page: every run in the table and the embedding.
    js(&page, "location.hash = '#/c/rail'").await;
    chrome
        .until(&page, "the component page", &format!("window.cosma.loaded?.runs === {PLAIN}"), Duration::from_secs(30))
        .await;
    let info = text(&page, "#runs-info").await;
    assert!(info.starts_with(&format!("{PLAIN} runs · 1 branches")), "{info}");
    let rows =
        js(&page, "[...document.querySelectorAll('.runs-row')].filter(r => !r.hidden).map(r => r.dataset.run)").await;
    assert_eq!(rows.as_array().unwrap().len(), PLAIN, "{rows}");
    assert!(text(&page, "#legend").await.contains("branch 0"));
    assert!(text(&page, "#emb-info").await.starts_with(&format!("{PLAIN} runs")));
    // Hover over the last point of the selected run names it.
    let hovered = js(
        &page,
        "(() => { const c = document.getElementById('embedding'), b = c.getBoundingClientRect();
          for (let y = 0; y < b.height; y += 3) for (let x = 0; x < b.width; x += 3) {
            c.dispatchEvent(new MouseEvent('mousemove', { clientX: b.left + x, clientY: b.top + y }));
            if (!document.getElementById('tip').hidden) return document.getElementById('tip').textContent;
          }
          return null; })()",
    )
    .await;
    assert!(hovered.as_str().is_some_and(|t| t.starts_with("run-") && t.contains("· step ")), "{hovered}");
    assert_eq!(js(&page, "document.getElementById('banner').hidden").await, Value::Bool(true));

    // The first dented run: the alert appears once it finished.
    let written = Instant::now();
    write_run(&root, "run-90", &dented, outward[0]);
    common::wait_for(&reports, "the dented run", Duration::from_secs(120), |r| {
        r.iter().filter(|x| matches!(x, Report::RunComplete { .. })).count() > PLAIN
    });
    let done = written.elapsed();
    chrome.until(
        &page,
        "the alert banner",
        "!document.getElementById('banner').hidden && document.getElementById('banner').textContent.includes('run-90')",
        Duration::from_secs(20),
    )
    .await;
    eprintln!(
        "alert shown {:.2} s after run-90 was written (the daemon reported it finished after {:.2} s)",
        written.elapsed().as_secs_f64(),
        done.as_secs_f64()
    );
    let banner = text(&page, "#banner").await;
    // Raised while its states came in, or when it finished.
    assert!(
        banner.contains("run run-90 of rail falls in no existing branch")
            || banner.contains("run run-90 of rail has left every known branch while running"),
        "{banner}"
    );
    chrome
        .until(
            &page,
            "the new run in the table",
            &format!("window.cosma.loaded?.runs === {}", PLAIN + 1),
            Duration::from_secs(20),
        )
        .await;
    screenshot(&page, "alert.png").await;

    // More runs like it: a second branch, and with it pattern scores.
    for (i, &r) in outward.iter().enumerate().skip(1) {
        write_run(&root, &format!("run-{:02}", 90 + i), &dented, r);
    }
    common::wait_for(&reports, "every run", Duration::from_secs(180), |r| {
        r.iter().filter(|x| matches!(x, Report::RunComplete { .. })).count() >= PLAIN + DENTED
    });
    chrome
        .until(
            &page,
            "two branches on the component page",
            &format!("window.cosma.loaded?.runs === {} && window.cosma.loaded?.branches === 2", PLAIN + DENTED),
            Duration::from_secs(60),
        )
        .await;
    let info = text(&page, "#runs-info").await;
    assert!(info.starts_with(&format!("{} runs · 2 branches", PLAIN + DENTED)), "{info}");
    let legend = text(&page, "#legend").await;
    assert!(legend.contains("branch 0") && legend.contains("branch 1"), "{legend}");

    // The alert's link: the run selected, its most different patches
    // outlined on the part, coloured by score.
    page.find_element("#banner-link").await.unwrap().click().await.unwrap();
    chrome.until(
        &page,
        "the alerted run on the part",
        "window.cosma.partShown?.run === 'run-90' && window.cosma.partShown?.scored && window.cosma.partShown?.outlined.length > 0",
        Duration::from_secs(30),
    )
    .await;
    let selected = js(&page, "document.querySelector('.runs-row.selected')?.dataset.run").await;
    assert_eq!(selected, "run-90");
    let part = text(&page, "#part-info").await;
    assert!(part.starts_with(&format!("run-90 · step {}", STEPS - 1)) && part.contains("outlined"), "{part}");
    assert_eq!(js(&page, "location.hash").await.as_str().unwrap().split('?').next(), Some("#/c/rail"));

    // The part as drawn: not blank, and the highest- and lowest-scoring
    // patches in view differ in colour.
    let samples = js(&page, "window.cosma.part.samples(24).filter(s => s.score !== null)").await;
    let samples = samples.as_array().unwrap();
    assert!(samples.len() > 10, "{samples:?}");
    let score = |s: &Value| s["score"].as_f64().unwrap();
    let high = samples.iter().max_by(|a, b| score(a).total_cmp(&score(b))).unwrap();
    let low = samples.iter().min_by(|a, b| score(a).total_cmp(&score(b))).unwrap();
    assert!(score(high) - score(low) > 0.3, "scores in view {} .. {}", score(low), score(high));
    let at = |s: &Value| (s["x"].as_f64().unwrap(), s["y"].as_f64().unwrap());
    let (px, drawn, outline) = part_pixels(&page, &[at(high), at(low)]).await;
    eprintln!(
        "part: {:.0} % of the canvas drawn, {outline} outline pixels; patch {} (score {:.2}) {:?}, patch {} (score {:.2}) {:?}",
        100.0 * drawn,
        high["patch"],
        score(high),
        px[0],
        low["patch"],
        score(low),
        px[1]
    );
    assert!(outline > 20, "{outline} pixels of the outlines drawn");
    assert!(drawn > 0.05, "the part covers {:.1} % of its canvas", 100.0 * drawn);
    let diff: u32 = (0..3).map(|k| px[0][k].abs_diff(px[1][k]) as u32).sum();
    assert!(diff > 60, "high {:?} and low {:?} look alike", px[0], px[1]);

    // A click on a patch: its score and its own embedding.
    let (x, y) = at(high);
    let b =
        js(&page, "(() => { const b = window.cosma.part.canvas.getBoundingClientRect(); return [b.left, b.top]; })()")
            .await;
    let point = chromiumoxide::layout::Point { x: b[0].as_f64().unwrap() + x, y: b[1].as_f64().unwrap() + y };
    page.click(point).await.unwrap();
    chrome
        .until(
            &page,
            "the clicked patch",
            "document.getElementById('patch-info').textContent.includes('its own embedding')",
            Duration::from_secs(20),
        )
        .await;
    let patch = text(&page, "#patch-info").await;
    assert!(patch.starts_with(&format!("patch {} · score {:.2}", high["patch"], score(high))), "{patch}");
    screenshot(&page, "component.png").await;

    // The overview lists the alert.
    js(&page, "location.hash = '#/'").await;
    chrome
        .until(
            &page,
            "the alert in the overview",
            "document.querySelector('#alerts li[data-alert]')?.textContent.includes('run-90')",
            Duration::from_secs(20),
        )
        .await;

    let errors = chrome.errors.lock().unwrap().clone();
    assert!(errors.is_empty(), "the browser console shows errors: {errors:#?}");
    chrome.close().await;
    stop_tx.send(()).unwrap();
    let summary = service.join().unwrap();
    assert_eq!(summary.alerts, 1, "{summary:?}");
    assert_eq!(finished(&reports), PLAIN + DENTED);
}

/// A component `name` of `runs` runs of `steps` steps in `store`, with
/// latents drawn for two branches (even and odd runs, apart in a few
/// patches), the analysis that says so and a headline score per patch.
fn fill(store: &cosma::store::Store, dir: &Path, name: &str, runs: usize, steps: usize) {
    use cosma::store::{AnalysisRecord, ComponentRecord, RunRecord, StepRecord};
    use rand::{rngs::StdRng, Rng, SeedableRng};
    const LATENT: usize = 8;
    let base = cosma::mesh::shapes::icosahedron();
    let (_, rest) = cosma::semireg::subdivide(&base, 2).unwrap();
    let patches = base.faces.len();
    store
        .put_component(&ComponentRecord {
            name: name.into(),
            reference: PathBuf::from(format!("/r/run-0000/{name}/step-000.obj")),
            level: 2,
            base_positions: base.positions.clone(),
            base_faces: base.faces.clone(),
            rest_positions: rest.positions.clone(),
            rest_faces: rest.faces.clone(),
            map: None,
            frame: cosma::component::Frame::IDENTITY,
            created: 1,
        })
        .unwrap();
    // Every step's source is one file of the rest shape: the part the
    // page draws for a run's step.
    let source = dir.join(format!("{name}.obj"));
    write_mesh(&source, &rest, None).unwrap();
    let mut rng = StdRng::seed_from_u64(runs as u64);
    let drift: Vec<f32> = (0..patches * LATENT).map(|_| rng.random::<f32>() - 0.5).collect();
    let names: Vec<String> = (0..runs).map(|r| format!("run-{r:04}")).collect();
    for (r, run) in names.iter().enumerate() {
        let branch = r % 2;
        let distance = rng.random::<f64>();
        let rec = RunRecord {
            name: run.clone(),
            finished: true,
            branch: Some(branch),
            distance: Some(distance),
            finished_seq: None,
            failed: None,
        };
        store.put_run(name, &rec).unwrap();
        for k in 0..steps {
            let t = k as f32 / (steps - 1) as f32;
            let latents = (0..patches * LATENT)
                .map(|i| {
                    // The branches part in patches 0..4, late in the run.
                    let apart = if i / LATENT < 4 && branch == 1 { 2.0 * t * t } else { 0.0 };
                    t * drift[i] + apart + 0.05 * (rng.random::<f32>() - 0.5)
                })
                .collect();
            let step =
                StepRecord { latents, size: 100, mtime_ns: 0, source: source.clone(), time: None, deleted_area: None };
            store.put_step(name, run, k as u64, &step).unwrap();
        }
    }
    let headline: Vec<f64> = (0..patches).map(|p| if p < 4 { 0.9 } else { 0.1 * rng.random::<f64>() }).collect();
    let labels: Vec<usize> = (0..runs).map(|r| r % 2).collect();
    let record: AnalysisRecord = serde_json::from_value(serde_json::json!({
        "runs": names,
        "branches": {"count": 2, "labels": labels, "distance": vec![0.5; runs], "nearest_other": vec![9.0; runs], "radius": [1.0, 1.0], "candidates": [], "silhouette": 0.8, "dims": 2, "explained": 0.9},
        "scores": null,
        "headline": headline,
    }))
    .unwrap();
    store.put_analysis(name, &record).unwrap();
    store.flush().unwrap();
}

fn min_median(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_renders_16_and_1000_runs() {
    let Some(chrome) = Chrome::start("the_dashboard_renders_16_and_1000_runs").await else { return };
    const STEPS: usize = 20;
    const LOADS: usize = 3;
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(cosma::store::Store::open(dir.path().join("store")).unwrap());
    let t = Instant::now();
    for runs in [16, 1000] {
        fill(&store, dir.path(), &format!("part-{runs}"), runs, STEPS);
    }
    eprintln!("store filled in {:.1} s", t.elapsed().as_secs_f64());
    let (alerts, _) = tokio::sync::broadcast::channel(4);
    let state = cosma::api::ApiState {
        store,
        counters: Arc::new(Counters::default()),
        token: None,
        alerts,
        stop: None,
        remesh: None,
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(cosma::api::serve(listener, state, async {
        let _ = stopped.await;
    }));
    let page = chrome.page("about:blank").await;
    eprintln!("runs  load (fetch + parse) ms  embedding draw ms  run table ms  table rows in the DOM  hover ms  table scroll ms  (min / median of {LOADS} loads, {STEPS} steps a run)");
    for runs in [16usize, 1000] {
        let mut timings: Vec<Value> = Vec::new();
        for load in 0..LOADS {
            page.goto(format!("http://{address}/?load={load}#/c/part-{runs}")).await.unwrap();
            chrome
                .until(
                    &page,
                    "the component page",
                    &format!("window.cosma.loaded?.runs === {runs}"),
                    Duration::from_secs(120),
                )
                .await;
            let extra = js(
                &page,
                "(() => { const c = document.getElementById('embedding'), b = c.getBoundingClientRect();
                  c.dispatchEvent(new MouseEvent('mousemove', { clientX: b.left + b.width / 2, clientY: b.top + b.height / 2 }));
                  const body = document.getElementById('runs'), t0 = performance.now();
                  body.scrollTop = body.scrollHeight; body.dispatchEvent(new Event('scroll'));
                  return { scroll_ms: performance.now() - t0, nodes: body.querySelectorAll('.runs-row').length }; })()",
            )
            .await;
            let mut t = js(&page, "window.cosma.timings").await;
            t["scroll_ms"] = extra["scroll_ms"].clone();
            t["nodes"] = extra["nodes"].clone();
            timings.push(t);
        }
        // What the page shows, and that the table stays virtual.
        assert!(text(&page, "#runs-info").await.starts_with(&format!("{runs} runs · 2 branches")));
        assert!(text(&page, "#emb-info").await.starts_with(&format!("{runs} runs")));
        let last = js(
            &page,
            "[...document.querySelectorAll('.runs-row')].filter(r => !r.hidden).map(r => r.dataset.run).pop()",
        )
        .await;
        assert_eq!(last, Value::String(format!("run-{:04}", runs - 1)), "the table scrolled to its end");
        let nodes = timings.iter().map(|t| t["nodes"].as_u64().unwrap()).max().unwrap();
        assert!(nodes < 40, "{nodes} row nodes for {runs} runs");
        let stat = |k: &str| min_median(timings.iter().map(|t| t[k].as_f64().unwrap_or(f64::NAN)).collect());
        let f = |k: &str| {
            let (a, b) = stat(k);
            format!("{a:.1} / {b:.1}")
        };
        eprintln!(
            "{runs:>5}  {:>24}  {:>17}  {:>12}  {:>21}  {:>8}  {:>15}",
            f("fetch_ms"),
            f("embedding_draw_ms"),
            f("table_ms"),
            nodes,
            f("hover_ms"),
            f("scroll_ms")
        );
    }
    let errors = chrome.errors.lock().unwrap().clone();
    assert!(errors.is_empty(), "the browser console shows errors: {errors:#?}");
    chrome.close().await;
    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}
