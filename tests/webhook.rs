//! Webhook delivery against tiny HTTP servers on 127.0.0.1: the body,
//! retries on 5xx, no retry on 404, giving up on a closed port, `send`
//! never blocking on a hanging receiver, the oldest alert dropped from a
//! full queue, and `stop` returning by its deadline (also mid-backoff).

use cosma::config::Webhook;
use cosma::daemon::webhook::{Notifier, NotifierOptions, WebhookStats};
use cosma::store::Alert;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the test server does with its n-th request (0-based).
#[derive(Debug, Clone, Copy)]
enum Answer {
    Status(u16),
    /// Answers this status after a pause.
    Late(Duration, u16),
    /// Reads the request and never answers.
    Hang,
}

/// One request as the server read it.
#[derive(Debug, Clone)]
struct Request {
    line: String,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Request {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }

    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("{e}: {:?}", String::from_utf8_lossy(&self.body)))
    }
}

/// A server answering each request (one per connection) by `script`.
struct Server {
    addr: SocketAddr,
    requests: Arc<Mutex<Vec<Request>>>,
}

impl Server {
    fn start(script: impl Fn(usize) -> Answer + Send + Sync + 'static) -> Server {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let requests = Arc::new(Mutex::new(Vec::new()));
        let seen = requests.clone();
        let script = Arc::new(script);
        std::thread::spawn(move || {
            for conn in listener.incoming() {
                let Ok(conn) = conn else { return };
                let (seen, script) = (seen.clone(), script.clone());
                // A thread per connection: a hanging answer holds up no other.
                std::thread::spawn(move || {
                    let Some(req) = read_request(&conn) else { return };
                    let n = {
                        let mut all = seen.lock().unwrap();
                        all.push(req);
                        all.len() - 1
                    };
                    let status = match script(n) {
                        Answer::Status(s) => s,
                        Answer::Late(d, s) => {
                            std::thread::sleep(d);
                            s
                        }
                        Answer::Hang => {
                            std::thread::sleep(Duration::from_secs(30));
                            return;
                        }
                    };
                    let body = format!("{{\"status\":{status}}}");
                    let _ = write!(
                        &conn,
                        "HTTP/1.1 {status} X\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                        body.len()
                    );
                });
            }
        });
        Server { addr, requests }
    }

    fn url(&self) -> String {
        format!("http://{}/hook/s3cret", self.addr)
    }

    fn count(&self) -> usize {
        self.requests.lock().unwrap().len()
    }

    fn requests(&self) -> Vec<Request> {
        self.requests.lock().unwrap().clone()
    }
}

fn read_request(conn: &TcpStream) -> Option<Request> {
    let mut r = BufReader::new(conn);
    let mut line = String::new();
    r.read_line(&mut line).ok()?;
    let mut headers = Vec::new();
    loop {
        let mut h = String::new();
        if r.read_line(&mut h).ok()? == 0 {
            return None;
        }
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        let (name, value) = h.split_once(':')?;
        headers.push((name.trim().to_string(), value.trim().to_string()));
    }
    let len = headers
        .iter()
        .find(|(n, _)| n.eq_ignore_ascii_case("content-length"))
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0);
    let mut body = vec![0; len];
    r.read_exact(&mut body).ok()?;
    Some(Request { line: line.trim_end().to_string(), headers, body })
}

fn alert(id: u64) -> Alert {
    Alert {
        id,
        time: 1_700_000_000,
        component: "rail".into(),
        run: format!("run-{id}"),
        window: [8, 19],
        distance: 4.25,
        patches: vec![(3, [0.5, 0.25, -1.0], 2.5), (7, [0.0, 1.0, 2.0], 1.5)],
        message: format!("run-{id} falls in no existing branch"),
        early: false,
        since: None,
        status: cosma::store::AlertStatus::Raised,
    }
}

fn hook(url: String, timeout_ms: u64, retries: u32) -> Webhook {
    Webhook { url, timeout: Duration::from_millis(timeout_ms), retries }
}

/// Short backoffs: 20 ms, 40 ms, 80 ms, ... up to 200 ms.
fn quick(queue: usize) -> NotifierOptions {
    NotifierOptions { queue, backoff: Duration::from_millis(20), backoff_cap: Duration::from_millis(200) }
}

/// Polls until `done` holds for the stats (at most 3 s).
fn wait_for(n: &Notifier, what: &str, done: impl Fn(&WebhookStats) -> bool) -> WebhookStats {
    let t = Instant::now();
    loop {
        let s = n.stats();
        if done(&s) {
            return s;
        }
        assert!(t.elapsed() < Duration::from_secs(3), "timed out waiting for {what}: {s:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn wait_until(what: &str, done: impl Fn() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < Duration::from_secs(3), "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn the_alert_arrives_as_json_with_its_fields() {
    let server = Server::start(|_| Answer::Status(204));
    let n = Notifier::start_with(vec![hook(server.url(), 1000, 2)], quick(8));
    n.send(&alert(42));
    let s = wait_for(&n, "delivery", |s| s.delivered == 1);
    assert_eq!((s.failed, s.retried, s.dropped, s.pending), (0, 0, 0, 0), "{s:?}");
    let reqs = server.requests();
    assert_eq!(reqs.len(), 1);
    let r = &reqs[0];
    assert!(r.line.starts_with("POST /hook/s3cret HTTP/1.1"), "{}", r.line);
    assert_eq!(r.header("content-type"), Some("application/json"));
    assert!(r.header("user-agent").is_some_and(|u| u.starts_with("cosma/")), "{:?}", r.headers);
    let body = r.json();
    assert_eq!(body["event"], "alert");
    let got: Alert = serde_json::from_value(body["alert"].clone()).unwrap();
    assert_eq!(got, alert(42));
    assert_eq!(body["alert"]["component"], "rail");
    assert_eq!(body["alert"]["window"], serde_json::json!([8, 19]));
    let end = n.stop(Duration::from_secs(1));
    assert_eq!((end.delivered, end.abandoned), (1, 0));
}

#[test]
fn two_500s_then_200_is_three_attempts_one_delivery_two_retries() {
    let server = Server::start(|n| Answer::Status(if n < 2 { 500 } else { 200 }));
    let n = Notifier::start_with(vec![hook(server.url(), 1000, 5)], quick(8));
    n.send(&alert(1));
    let s = wait_for(&n, "delivery", |s| s.delivered == 1);
    assert_eq!((s.delivered, s.retried, s.failed), (1, 2, 0), "{s:?}");
    assert_eq!(server.count(), 3);
    // Every attempt carries the same body.
    let bodies: Vec<Vec<u8>> = server.requests().into_iter().map(|r| r.body).collect();
    assert!(bodies.windows(2).all(|w| w[0] == w[1]));
    n.stop(Duration::from_secs(1));
}

#[test]
fn a_404_is_not_retried_and_counts_failed() {
    let server = Server::start(|_| Answer::Status(404));
    let n = Notifier::start_with(vec![hook(server.url(), 1000, 5)], quick(8));
    n.send(&alert(1));
    let s = wait_for(&n, "failure", |s| s.failed == 1);
    // Longer than the first backoffs: a retry would have come by now.
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(server.count(), 1);
    assert_eq!(n.stats(), s);
    assert_eq!((s.delivered, s.retried, s.failed), (0, 0, 1), "{s:?}");
    n.stop(Duration::from_secs(1));
}

#[test]
fn a_429_and_a_408_are_retried() {
    let server = Server::start(|n| Answer::Status([429, 408, 200][n.min(2)]));
    let n = Notifier::start_with(vec![hook(server.url(), 1000, 2)], quick(8));
    n.send(&alert(1));
    let s = wait_for(&n, "delivery", |s| s.delivered == 1);
    assert_eq!((s.retried, s.failed, server.count()), (2, 0, 3), "{s:?}");
    n.stop(Duration::from_secs(1));
}

#[test]
fn a_closed_port_gives_up_after_retries_plus_one_attempts() {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let retries = 3;
    let n = Notifier::start_with(vec![hook(format!("http://127.0.0.1:{port}/hook"), 300, retries)], quick(8));
    let t = Instant::now();
    n.send(&alert(1));
    let s = wait_for(&n, "giving up", |s| s.failed == 1);
    let took = t.elapsed();
    assert_eq!((s.delivered, s.retried, s.failed, s.pending), (0, retries as u64, 1, 0), "{s:?}");
    // Refused at once, so the backoffs are the time: 20 + 40 + 80 ms.
    assert!(took >= Duration::from_millis(140), "{took:?}");
    assert!(took < Duration::from_millis(1000), "{took:?}");
    n.stop(Duration::from_secs(1));
}

#[test]
fn send_returns_at_once_while_the_receiver_hangs() {
    let server = Server::start(|_| Answer::Hang);
    let n = Notifier::start_with(vec![hook(server.url(), 300, 5)], quick(16));
    let t = Instant::now();
    for id in 0..100 {
        n.send(&alert(id));
    }
    let took = t.elapsed();
    assert!(took < Duration::from_millis(50), "100 sends took {took:?}");
    let s = n.stats();
    // 16 queued, at most one in flight, the rest dropped.
    assert!((83..=84).contains(&s.dropped), "{s:?}");
    assert_eq!(s.pending + s.dropped, 100, "{s:?}");
    let t = Instant::now();
    let end = n.stop(Duration::from_millis(200));
    let took = t.elapsed();
    assert!(took >= Duration::from_millis(195) && took < Duration::from_millis(350), "stop took {took:?}");
    assert_eq!(end.abandoned, s.pending, "{end:?}");
    assert_eq!(end.delivered, 0);
}

#[test]
fn stop_with_a_hanging_receiver_returns_near_its_deadline() {
    let server = Server::start(|_| Answer::Hang);
    // The attempt's own timeout is far past the deadline.
    let n = Notifier::start_with(vec![hook(server.url(), 5000, 5)], quick(8));
    n.send(&alert(1));
    wait_until("the request", || server.count() == 1);
    let t = Instant::now();
    let end = n.stop(Duration::from_millis(250));
    let took = t.elapsed();
    assert!(took >= Duration::from_millis(245) && took < Duration::from_millis(400), "stop took {took:?}");
    assert_eq!((end.abandoned, end.delivered, end.failed, end.pending), (1, 0, 0, 0), "{end:?}");
}

#[test]
fn stop_cuts_a_backoff_short() {
    let server = Server::start(|_| Answer::Status(503));
    let slow = NotifierOptions { queue: 8, backoff: Duration::from_secs(5), backoff_cap: Duration::from_secs(30) };
    let n = Notifier::start_with(vec![hook(server.url(), 1000, 5)], slow);
    n.send(&alert(1));
    wait_until("the first attempt", || server.count() == 1);
    // Give the answer time to arrive: the thread is in its 5 s backoff.
    std::thread::sleep(Duration::from_millis(50));
    let t = Instant::now();
    let end = n.stop(Duration::from_millis(100));
    let took = t.elapsed();
    assert!(took < Duration::from_millis(250), "stop took {took:?}");
    assert_eq!((end.abandoned, end.retried, server.count()), (1, 0, 1), "{end:?}");
}

#[test]
fn stop_delivers_what_is_queued_and_returns_when_done() {
    let server = Server::start(|_| Answer::Late(Duration::from_millis(20), 200));
    let n = Notifier::start_with(vec![hook(server.url(), 1000, 2)], quick(8));
    for id in 0..5 {
        n.send(&alert(id));
    }
    let t = Instant::now();
    let end = n.stop(Duration::from_secs(3));
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
    assert_eq!((end.delivered, end.abandoned, end.pending), (5, 0, 0), "{end:?}");
    let ids: Vec<Value> = server.requests().iter().map(|r| r.json()["alert"]["id"].clone()).collect();
    assert_eq!(ids, (0..5).map(Value::from).collect::<Vec<_>>());
}

#[test]
fn a_full_queue_drops_the_oldest_alert() {
    // The first delivery takes a while; meanwhile the queue (2) overflows.
    let server =
        Server::start(|n| if n == 0 { Answer::Late(Duration::from_millis(200), 200) } else { Answer::Status(200) });
    let n = Notifier::start_with(vec![hook(server.url(), 2000, 0)], quick(2));
    n.send(&alert(1));
    wait_until("the first request", || server.count() == 1);
    for id in 2..=5 {
        n.send(&alert(id));
    }
    assert_eq!(n.stats().dropped, 2);
    let s = wait_for(&n, "deliveries", |s| s.delivered == 3);
    assert_eq!(s.pending, 0, "{s:?}");
    let ids: Vec<Value> = server.requests().iter().map(|r| r.json()["alert"]["id"].clone()).collect();
    assert_eq!(ids, [1, 4, 5].map(Value::from));
    n.stop(Duration::from_secs(1));
}

#[test]
fn a_hanging_hook_does_not_hold_up_another() {
    let hanging = Server::start(|_| Answer::Hang);
    let fine = Server::start(|_| Answer::Status(200));
    let n = Notifier::start_with(vec![hook(hanging.url(), 2000, 1), hook(fine.url(), 1000, 1)], quick(8));
    let t = Instant::now();
    for id in 0..3 {
        n.send(&alert(id));
    }
    wait_for(&n, "the healthy hook", |s| s.delivered == 3);
    assert!(t.elapsed() < Duration::from_millis(500), "{:?}", t.elapsed());
    let end = n.stop(Duration::from_millis(50));
    assert_eq!((end.delivered, end.abandoned), (3, 3), "{end:?}");
}
