//! `cosma query`: the HTTP API's queries from the command line, against a
//! running daemon (`cosma serve`).
//!
//! The daemon is found by `--url`, else by `http.address` of `--config
//! FILE`, else by the built-in default (`127.0.0.1:8080`). The token is
//! `--token`, else `COSMA_TOKEN`, else `http.token` of `--config FILE`.
//! Answers are printed as pretty JSON, or with `--table` as a short table
//! (components, runs, alerts, failures). `follow` prints each new alert of
//! `/alerts/stream` as it is raised, until Ctrl-C. `remesh` is the one
//! action: it asks the daemon for a component's new template.

use anyhow::{anyhow, bail, Context, Result};
use cosma::api::types::{
    Alert, ComponentDetail, ComponentSummary, Embedding, ErrorAnswer, Failure, Health, RemeshRequestBody, Retemplated,
    RunSummary, Scores, StillRunning,
};
use cosma::config::{Config, TOKEN_ENV};
use serde::{de::DeserializeOwned, Serialize};
use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// `cosma query [--url URL] [--token T] [--config FILE] [--table] WHAT`.
#[derive(Debug, clap::Args)]
pub struct QueryArgs {
    /// The daemon, `http://HOST:PORT` (default: `http.address` of --config,
    /// else of the built-in configuration).
    #[arg(long)]
    pub url: Option<String>,
    /// Bearer token (default: $COSMA_TOKEN, else `http.token` of --config).
    #[arg(long)]
    pub token: Option<String>,
    /// Take the daemon's address and token from this configuration file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A short table instead of JSON (components, runs, alerts, failures,
    /// follow).
    #[arg(long, global = true)]
    pub table: bool,
    /// Seconds to wait for an answer (`follow` waits for alerts forever).
    #[arg(long, default_value_t = 30)]
    pub timeout: u64,
    /// What to ask.
    #[command(subcommand)]
    pub what: What,
}

/// The queries: one per API endpoint.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// `/health`: the daemon is up, and how many timesteps it holds.
    Health,
    /// `/metrics`: the counters (Prometheus text).
    Metrics,
    /// `/components`: every component with its runs and branches.
    Components,
    /// `/components/C`: one component, with its mesh sizes and reference.
    Component {
        /// Component name.
        component: String,
    },
    /// `/components/C/runs`: the runs, their branches and step counts.
    Runs {
        /// Component name.
        component: String,
    },
    /// `/components/C/scores`: the pattern score and centroid of every patch.
    Scores {
        /// Component name.
        component: String,
    },
    /// `/components/C/embedding`: the 2D shape PCA of every step of every run.
    Embedding {
        /// Component name.
        component: String,
    },
    /// `/components/C/scores.vtk`: the scores on the mesh, for ParaView.
    Vtk {
        /// Component name.
        component: String,
        /// File to write (`-`: standard output).
        #[arg(short, long)]
        out: PathBuf,
    },
    /// `/alerts`: every alert, oldest first.
    Alerts,
    /// `/failures`: the timestep files that could not be ingested, with
    /// their last error.
    Failures,
    /// `/alerts/stream`: print each new alert as it is raised, until Ctrl-C.
    Follow,
    /// `POST /components/C/remesh`: replace the component's template by its
    /// mesh at a run's step, keeping its runs (every stored step encoded
    /// again). Prints what was done, or, when it takes longer than the
    /// daemon waits, that it goes on (the daemon logs the end).
    Remesh {
        /// Component name.
        component: String,
        /// The run whose step becomes the template.
        #[arg(long)]
        run: String,
        /// That step (a mesh file's number, a d3plot state's index).
        #[arg(long)]
        step: u64,
    },
}

/// Where the daemon is and what to show it.
struct Daemon {
    /// `http://host:port`, no trailing slash.
    base: String,
    token: Option<String>,
    timeout: Duration,
}

/// Runs `cosma query`.
pub fn query(args: &QueryArgs) -> Result<()> {
    let daemon = daemon(args)?;
    let table = args.table;
    if table
        && !matches!(args.what, What::Components | What::Runs { .. } | What::Alerts | What::Failures | What::Follow)
    {
        bail!("--table is for components, runs, alerts, failures and follow; the others print JSON");
    }
    match &args.what {
        What::Health => print_json(&daemon.json::<Health>("/health")?),
        What::Metrics => print!("{}", daemon.text("/metrics")?),
        What::Components => {
            let v: Vec<ComponentSummary> = daemon.json("/components")?;
            if table {
                print!("{}", components_table(&v));
            } else {
                print_json(&v);
            }
        }
        What::Component { component } => print_json(&daemon.json::<ComponentDetail>(&component_path(component, ""))?),
        What::Runs { component } => {
            let v: Vec<RunSummary> = daemon.json(&component_path(component, "/runs"))?;
            if table {
                print!("{}", runs_table(&v));
            } else {
                print_json(&v);
            }
        }
        What::Scores { component } => print_json(&daemon.json::<Scores>(&component_path(component, "/scores"))?),
        What::Embedding { component } => {
            print_json(&daemon.json::<Embedding>(&component_path(component, "/embedding"))?)
        }
        What::Vtk { component, out } => {
            let text = daemon.text(&component_path(component, "/scores.vtk"))?;
            if out.as_os_str() == "-" {
                print!("{text}");
            } else {
                std::fs::write(out, &text).with_context(|| format!("writing {}", out.display()))?;
                eprintln!("wrote {} ({} bytes)", out.display(), text.len());
            }
        }
        What::Alerts => {
            let v: Vec<Alert> = daemon.json("/alerts")?;
            if table {
                print!("{}", alerts_table(&v));
            } else {
                print_json(&v);
            }
        }
        What::Failures => {
            let v: Vec<Failure> = daemon.json("/failures")?;
            if table {
                print!("{}", failures_table(&v));
            } else {
                print_json(&v);
            }
        }
        What::Follow => daemon.follow(table)?,
        What::Remesh { component, run, step } => {
            let body = serde_json::to_string(&RemeshRequestBody { run: run.clone(), step: *step })?;
            let path = component_path(component, "/remesh");
            // The daemon waits up to REPLY_WAIT before it answers 202.
            let timeout = daemon.timeout.max(cosma::api::operator::REPLY_WAIT + Duration::from_secs(10));
            let mut response = daemon.send("POST", &path, Some(&body), Some(timeout))?;
            let status = response.status().as_u16();
            let text = response.body_mut().with_config().limit(1 << 20).read_to_string()?;
            if status == 202 {
                let still: StillRunning = serde_json::from_str(&text)
                    .with_context(|| format!("POST {path}: the answer is not what this cosma expects"))?;
                print_json(&still);
            } else {
                let done: Retemplated = serde_json::from_str(&text)
                    .with_context(|| format!("POST {path}: the answer is not what this cosma expects"))?;
                print_json(&done);
            }
        }
    }
    Ok(())
}

/// The daemon's URL and token from the arguments, the environment, the
/// configuration file or the defaults (in that order).
fn daemon(args: &QueryArgs) -> Result<Daemon> {
    let config = args.config.as_ref().map(Config::load).transpose()?;
    let base = match (&args.url, &config) {
        (Some(url), _) => normalise_url(url)?,
        (None, Some(cfg)) => {
            let file = args.config.as_ref().map(|p| p.display().to_string()).unwrap_or_default();
            url_of(cfg.http.address).with_context(|| format!("http.address of {file}"))?
        }
        (None, None) => url_of(Config::default().http.address)?,
    };
    let token = args
        .token
        .clone()
        .filter(|t| !t.is_empty())
        .or_else(|| std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()))
        .or_else(|| config.and_then(|c| c.http.token));
    Ok(Daemon { base, token, timeout: Duration::from_secs(args.timeout.max(1)) })
}

/// `http://` + `url` unless it has a scheme; no trailing slash.
fn normalise_url(url: &str) -> Result<String> {
    let url = url.trim().trim_end_matches('/');
    if url.is_empty() {
        bail!("--url is empty");
    }
    let lower = url.to_ascii_lowercase();
    if lower.starts_with("http://") || lower.starts_with("https://") {
        Ok(url.to_string())
    } else if lower.contains("://") {
        bail!("--url {url:?}: only http:// and https:// are supported")
    } else {
        Ok(format!("http://{url}"))
    }
}

/// The URL a client reaches a listen address at: an unspecified address
/// (`0.0.0.0`, `[::]`) is reached on loopback.
fn url_of(address: SocketAddr) -> Result<String> {
    if address.port() == 0 {
        bail!("{address} has port 0 (the daemon picks a free port at start): pass --url");
    }
    let ip = match address.ip() {
        std::net::IpAddr::V4(ip) if ip.is_unspecified() => std::net::Ipv4Addr::LOCALHOST.into(),
        std::net::IpAddr::V6(ip) if ip.is_unspecified() => std::net::Ipv6Addr::LOCALHOST.into(),
        ip => ip,
    };
    Ok(format!("http://{}", SocketAddr::new(ip, address.port())))
}

/// `/components/<name><rest>`, the name percent-encoded.
fn component_path(name: &str, rest: &str) -> String {
    let mut out = String::from("/components/");
    for b in name.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out.push_str(rest);
    out
}

impl Daemon {
    fn agent(&self, timeout: Option<Duration>) -> ureq::Agent {
        ureq::Agent::config_builder()
            .timeout_global(timeout)
            .timeout_connect(Some(self.timeout.min(Duration::from_secs(10))))
            .http_status_as_error(false)
            .user_agent(concat!("cosma/", env!("CARGO_PKG_VERSION")))
            .tls_config(cosma::daemon::webhook::tls_config())
            .build()
            .new_agent()
    }

    /// GET `path`; the response if it is 2xx, else the daemon's error
    /// as a sentence.
    fn get(&self, path: &str, timeout: Option<Duration>) -> Result<ureq::http::Response<ureq::Body>> {
        self.send("GET", path, None, timeout)
    }

    /// `method` (GET, or POST with a JSON `body`) on `path`; as [`Daemon::get`].
    fn send(
        &self,
        method: &str,
        path: &str,
        body: Option<&str>,
        timeout: Option<Duration>,
    ) -> Result<ureq::http::Response<ureq::Body>> {
        let url = format!("{}{path}", self.base);
        let auth = self.token.as_ref().map(|t| format!("Bearer {t}"));
        let sent = match body {
            None => {
                let mut request = self.agent(timeout).get(&url);
                if let Some(a) = &auth {
                    request = request.header("Authorization", a);
                }
                request.call()
            }
            Some(body) => {
                let mut request = self.agent(timeout).post(&url).header("Content-Type", "application/json");
                if let Some(a) = &auth {
                    request = request.header("Authorization", a);
                }
                request.send(body)
            }
        };
        let mut response = sent.map_err(|e| self.transport_error(e))?;
        let status = response.status().as_u16();
        if (200..300).contains(&status) {
            return Ok(response);
        }
        let body = response.body_mut().with_config().limit(1 << 20).read_to_string().unwrap_or_default();
        // The API answers `{"error": "..."}`; anything else is shown as is.
        let message = serde_json::from_str::<ErrorAnswer>(&body)
            .map(|e| e.error)
            .unwrap_or_else(|_| body.trim().chars().take(300).collect());
        Err(match status {
            401 if self.token.is_some() => {
                anyhow!("the daemon at {} refused the token (--token or {TOKEN_ENV}): {message}", self.base)
            }
            401 => anyhow!("the daemon wants a token: --token or {TOKEN_ENV}"),
            404 if message == "no such endpoint" => {
                anyhow!(
                    "{method} {path}: the daemon at {} has no such endpoint (is it older than this cosma?)",
                    self.base
                )
            }
            400 | 404 | 409 => anyhow!("{message}"),
            _ => anyhow!("{method} {path}: HTTP {status} from the daemon at {}: {message}", self.base),
        })
    }

    fn transport_error(&self, e: ureq::Error) -> anyhow::Error {
        match &e {
            ureq::Error::Io(io)
                if matches!(
                    io.kind(),
                    std::io::ErrorKind::ConnectionRefused
                        | std::io::ErrorKind::ConnectionReset
                        | std::io::ErrorKind::AddrNotAvailable
                ) =>
            {
                anyhow!("no cosma daemon at {} (is `cosma serve` running?)", self.base)
            }
            ureq::Error::ConnectionFailed => anyhow!("no cosma daemon at {} (is `cosma serve` running?)", self.base),
            ureq::Error::HostNotFound => anyhow!("{}: host not found", self.base),
            ureq::Error::Timeout(_) => {
                anyhow!("no answer from the daemon at {} within {} s (--timeout)", self.base, self.timeout.as_secs())
            }
            _ => anyhow!("{}: {e}", self.base),
        }
    }

    fn text(&self, path: &str) -> Result<String> {
        let mut response = self.get(path, Some(self.timeout))?;
        response
            .body_mut()
            .with_config()
            .limit(1 << 30)
            .read_to_string()
            .with_context(|| format!("reading the answer to GET {path}"))
    }

    /// GET `path` and its answer read as `T`.
    fn json<T: DeserializeOwned>(&self, path: &str) -> Result<T> {
        let text = self.text(path)?;
        serde_json::from_str(&text).with_context(|| format!("GET {path}: the answer is not what this cosma expects"))
    }

    /// Prints every alert of `/alerts/stream` until the stream ends (the
    /// daemon stopped) or the process is interrupted.
    fn follow(&self, table: bool) -> Result<()> {
        let response = self.get("/alerts/stream", None)?;
        let reader = BufReader::new(response.into_body().into_reader());
        let mut event = String::new();
        let mut data = String::new();
        let stdout = std::io::stdout();
        for line in reader.lines() {
            let line = line.context("reading the alert stream")?;
            if line.is_empty() {
                // An event is complete.
                match event.as_str() {
                    "alert" | "" if !data.is_empty() => match serde_json::from_str::<Alert>(&data) {
                        Ok(alert) => {
                            let mut out = stdout.lock();
                            if table {
                                writeln!(out, "{}", alert_line(&alert))?;
                            } else {
                                writeln!(out, "{}", pretty(&alert))?;
                            }
                            out.flush()?;
                        }
                        Err(e) => eprintln!("cosma: an alert this cosma cannot read ({e}): {data}"),
                    },
                    "lagged" => eprintln!("cosma: missed some alerts ({data}); `cosma query alerts` has them all"),
                    _ => {}
                }
                event.clear();
                data.clear();
            } else if let Some(comment) = line.strip_prefix(':') {
                if comment.trim() == "connected" {
                    eprintln!("following the alerts of {} (Ctrl-C to stop)", self.base);
                }
            } else if let Some(v) = line.strip_prefix("event:") {
                event = v.trim().to_string();
            } else if let Some(v) = line.strip_prefix("data:") {
                if !data.is_empty() {
                    data.push('\n');
                }
                data.push_str(v.strip_prefix(' ').unwrap_or(v));
            }
        }
        bail!("the daemon at {} ended the alert stream (stopped?)", self.base)
    }
}

fn pretty(v: &impl Serialize) -> String {
    serde_json::to_string_pretty(v).expect("answers serialise")
}

fn print_json(v: &impl Serialize) {
    println!("{}", pretty(v));
}

/// A cell: `-` for none.
fn cell(v: Option<impl ToString>) -> String {
    v.map_or_else(|| "-".into(), |v| v.to_string())
}

/// A number of a table: two decimals, `-` for none (or NaN, which JSON
/// carries as null).
fn decimals(v: Option<f64>) -> String {
    v.filter(|v| !v.is_nan()).map_or_else(|| "-".into(), |v| format!("{v:.2}"))
}

/// Left-aligned columns two spaces apart, the last one unpadded; `empty`
/// when there are no rows.
fn table(headers: &[&str], rows: &[Vec<String>], empty: &str) -> String {
    if rows.is_empty() {
        return format!("{empty}\n");
    }
    let mut widths: Vec<usize> = headers.iter().map(|h| h.chars().count()).collect();
    for row in rows {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    let mut out = String::new();
    let header_row: Vec<String> = headers.iter().map(|h| h.to_string()).collect();
    for row in std::iter::once(&header_row).chain(rows) {
        let last = row.len().saturating_sub(1);
        let line: Vec<String> = row
            .iter()
            .enumerate()
            .map(|(i, c)| if i == last { c.clone() } else { format!("{c:<w$}", w = widths[i]) })
            .collect();
        out.push_str(line.join("  ").trim_end());
        out.push('\n');
    }
    out
}

fn components_table(v: &[ComponentSummary]) -> String {
    let r: Vec<Vec<String>> = v
        .iter()
        .map(|c| {
            vec![
                c.name.clone(),
                c.level.to_string(),
                c.patches.to_string(),
                c.runs.to_string(),
                c.finished_runs.to_string(),
                cell(c.branches),
            ]
        })
        .collect();
    table(&["COMPONENT", "LEVEL", "PATCHES", "RUNS", "FINISHED", "BRANCHES"], &r, "no components yet")
}

fn runs_table(v: &[RunSummary]) -> String {
    let r: Vec<Vec<String>> = v
        .iter()
        .map(|x| {
            vec![
                x.name.clone(),
                if x.finished { "yes" } else { "no" }.into(),
                cell(x.branch),
                decimals(x.distance),
                x.steps.to_string(),
                cell(x.first_step),
                cell(x.last_step),
                x.live.as_ref().map_or_else(String::new, now),
            ]
        })
        .collect();
    table(&["RUN", "FINISHED", "BRANCH", "DISTANCE", "STEPS", "FIRST", "LAST", "NOW"], &r, "no runs yet")
}

/// Where a running run stands: its latest judged step, the nearest branch
/// and its distance against that branch's threshold.
fn now(l: &cosma::store::LiveRecord) -> String {
    let verdict = if l.outside { "outside every branch" } else { "inside" };
    format!("step {}: {verdict}, {:.1} from branch {} (threshold {:.1})", l.step, l.distance, l.nearest, l.threshold)
}

fn alerts_table(v: &[Alert]) -> String {
    let r: Vec<Vec<String>> = v
        .iter()
        .map(|a| {
            vec![
                a.id.to_string(),
                utc(a.time),
                a.component.clone(),
                a.run.clone(),
                format!("{}-{}", a.window[0], a.window[1]),
                decimals(Some(a.distance)),
                a.kind().to_string(),
                a.message.clone(),
            ]
        })
        .collect();
    table(&["ID", "TIME (UTC)", "COMPONENT", "RUN", "STEPS", "DISTANCE", "KIND", "MESSAGE"], &r, "no alerts")
}

fn failures_table(v: &[Failure]) -> String {
    let r: Vec<Vec<String>> = v
        .iter()
        .map(|f| {
            // The first line of the error: a table row is one line.
            let error = f.error.lines().next().unwrap_or_default().to_string();
            vec![f.path.display().to_string(), f.count.to_string(), utc(f.last), error]
        })
        .collect();
    table(&["PATH", "TIMES", "LAST (UTC)", "ERROR"], &r, "no failed timesteps")
}

/// One line per alert for `follow --table`.
fn alert_line(a: &Alert) -> String {
    format!("{}  {}  {}  {}", utc(a.time), a.component, a.run, a.message)
}

/// Seconds since the epoch as `YYYY-MM-DD HH:MM:SS` (UTC).
fn utc(secs: u64) -> String {
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Days to the civil date (H. Hinnant's algorithm, proleptic Gregorian).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// An answer as the API sends it, read as `cosma query` reads it.
    fn typed<T: DeserializeOwned>(v: serde_json::Value) -> Vec<T> {
        serde_json::from_value(v).unwrap()
    }

    #[test]
    fn utc_dates() {
        assert_eq!(utc(0), "1970-01-01 00:00:00");
        assert_eq!(utc(951_782_400), "2000-02-29 00:00:00");
        assert_eq!(utc(1_700_000_000), "2023-11-14 22:13:20");
    }

    #[test]
    fn urls() {
        assert_eq!(normalise_url("127.0.0.1:7878/").unwrap(), "http://127.0.0.1:7878");
        assert_eq!(normalise_url("https://cosma.example:443").unwrap(), "https://cosma.example:443");
        assert!(normalise_url("ftp://x").is_err());
        assert_eq!(url_of("0.0.0.0:8080".parse().unwrap()).unwrap(), "http://127.0.0.1:8080");
        assert_eq!(url_of("[::]:9".parse().unwrap()).unwrap(), "http://[::1]:9");
        assert!(url_of("127.0.0.1:0".parse().unwrap()).unwrap_err().to_string().contains("--url"));
        assert_eq!(component_path("front rail/2", "/runs"), "/components/front%20rail%2F2/runs");
    }

    #[test]
    fn tables() {
        let v = json!([
            {"name": "rail", "level": 4, "patches": 100, "runs": 9, "finished_runs": 9, "branches": 2},
            {"name": "crossmember", "level": 4, "patches": 80, "runs": 1, "finished_runs": 0, "branches": null},
        ]);
        assert_eq!(
            components_table(&typed(v)),
            "COMPONENT    LEVEL  PATCHES  RUNS  FINISHED  BRANCHES\n\
             rail         4      100      9     9         2\n\
             crossmember  4      80       1     0         -\n"
        );
        assert_eq!(components_table(&[]), "no components yet\n");
        let f = json!([{"path": "/r/a/rail/step-003.obj", "error": "line 7: bad face\nmore", "first": 0, "last": 60, "count": 2}]);
        assert_eq!(
            failures_table(&typed(f)),
            "PATH                    TIMES  LAST (UTC)           ERROR\n\
             /r/a/rail/step-003.obj  2      1970-01-01 00:01:00  line 7: bad face\n"
        );
        let a = json!([{"id": 3, "time": 0, "component": "rail", "run": "r9", "window": [8, 19], "distance": 4.25, "patches": [], "message": "new"}]);
        assert!(alerts_table(&typed(a.clone()))
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("3   1970-01-01 00:00:00  rail       r9   8-19   4.25"));
        // An alert of an older store (no kind kept) was raised at its run's end.
        assert!(alerts_table(&typed(a)).lines().nth(1).unwrap().contains("4.25      end   new"));
        let e = json!([{"id": 4, "time": 0, "component": "rail", "run": "r9", "window": [5, 6], "distance": 9.5, "patches": [], "message": "left", "early": true, "since": 0.005, "status": "withdrawn"}]);
        assert!(alerts_table(&typed(e)).lines().nth(1).unwrap().contains("9.50      early, withdrawn  left"));
        let r = json!([
            {"name": "r1", "finished": true, "branch": 0, "distance": 0.5, "steps": 20, "first_step": 0, "last_step": 19, "failed": null, "times": null, "deleted_area": null},
            {"name": "r2", "finished": false, "branch": null, "distance": null, "steps": 7, "first_step": 0, "last_step": 6, "failed": null, "times": null, "deleted_area": null,
             "live": {"step": 6, "time": 6.0, "nearest": 1, "distance": 9.5, "threshold": 4.5, "outside": true, "states": 7}},
        ]);
        let t = runs_table(&typed(r));
        assert!(t.lines().next().unwrap().ends_with("LAST  NOW"), "{t}");
        assert!(
            t.lines()
                .nth(2)
                .unwrap()
                .ends_with("6     step 6: outside every branch, 9.5 from branch 1 (threshold 4.5)"),
            "{t}"
        );
    }
}
