//! The browser dashboard's static files, built into the binary: `GET /`
//! is the page, `/dashboard/...` its script, style sheet and the vendored
//! three.js (MIT, its licence beside it at
//! `/dashboard/vendor/three-0.187.0/LICENSE`). Nothing is fetched from
//! elsewhere.
//!
//! The files hold no data, so they are served without the token (a
//! browser navigation cannot send an `Authorization` header); the page
//! asks the user for the token once, keeps it in `sessionStorage` and
//! sends it as a header with every data request it makes.
//!
//! Caching: the page, its script and style sheet are `no-cache` with an
//! `ETag` (a browser revalidates and gets `304` while the binary is the
//! same); the vendored files live under a versioned path and are
//! `immutable`.

use axum::extract::Path;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use std::sync::OnceLock;

/// One file of the dashboard.
#[derive(Debug)]
pub struct Asset {
    /// Its path under `/dashboard/` (the page itself: `index.html`, served at `/`).
    pub path: &'static str,
    /// The `Content-Type` it is served with.
    pub content_type: &'static str,
    /// Whether it may be cached for good (a versioned vendored file).
    pub immutable: bool,
    /// Its bytes.
    pub body: &'static [u8],
}

macro_rules! asset {
    ($path:literal, $type:expr, $immutable:literal) => {
        Asset { path: $path, content_type: $type, immutable: $immutable, body: include_bytes!($path) }
    };
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file of the dashboard.
pub static ASSETS: [Asset; 7] = [
    asset!("index.html", "text/html; charset=utf-8", false),
    asset!("app.js", JS, false),
    asset!("style.css", "text/css; charset=utf-8", false),
    asset!("vendor/three-0.187.0/three.module.js", JS, true),
    asset!("vendor/three-0.187.0/three.core.js", JS, true),
    asset!("vendor/three-0.187.0/OrbitControls.js", JS, true),
    asset!("vendor/three-0.187.0/LICENSE", "text/plain; charset=utf-8", true),
];

/// The asset at `path` (under `/dashboard/`), if there is one.
pub fn asset(path: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.path == path)
}

/// A strong entity tag of `body`: 64-bit FNV-1a, quoted. Not a secure
/// hash; it only has to change when the file does.
pub fn etag(body: &[u8]) -> String {
    let hash = body.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3));
    format!("\"{hash:016x}\"")
}

/// Whether an `If-None-Match` value names `tag` (or is `*`).
pub fn none_match(value: &str, tag: &str) -> bool {
    value.split(',').map(|v| v.trim()).any(|v| v == "*" || v == tag || v.strip_prefix("W/") == Some(tag))
}

/// The entity tags of [`ASSETS`], in their order, computed once.
fn etags() -> &'static [String] {
    static TAGS: OnceLock<Vec<String>> = OnceLock::new();
    TAGS.get_or_init(|| ASSETS.iter().map(|a| etag(a.body)).collect())
}

/// The dashboard's routes: `/` and `/dashboard/{*path}`, no token.
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new().route("/", get(|headers: HeaderMap| async move { serve("index.html", &headers) })).route(
        "/dashboard/{*path}",
        get(|Path(path): Path<String>, headers: HeaderMap| async move { serve(&path, &headers) }),
    )
}

/// Answers `path` with its caching headers, `304` when the client holds
/// it already, `404` for a file the dashboard does not have.
fn serve(path: &str, headers: &HeaderMap) -> Response {
    let Some(i) = ASSETS.iter().position(|a| a.path == path) else {
        return super::ApiError::new(StatusCode::NOT_FOUND, format!("the dashboard has no file {path:?}"))
            .into_response();
    };
    let (a, tag) = (&ASSETS[i], &etags()[i]);
    let cache = if a.immutable { "public, max-age=31536000, immutable" } else { "no-cache" };
    let fresh = headers.get(header::IF_NONE_MATCH).and_then(|v| v.to_str().ok()).is_some_and(|v| none_match(v, tag));
    let mut r = if fresh { StatusCode::NOT_MODIFIED.into_response() } else { a.body.into_response() };
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(a.content_type));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    h.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    if let Ok(v) = HeaderValue::from_str(tag) {
        h.insert(header::ETAG, v);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_file_the_page_names_is_an_asset() {
        let page = std::str::from_utf8(asset("index.html").unwrap().body).unwrap();
        let script = std::str::from_utf8(asset("app.js").unwrap().body).unwrap();
        let named = [
            (page, "app.js"),
            (page, "style.css"),
            (page, "vendor/three-0.187.0/three.module.js"),
            (script, "vendor/three-0.187.0/OrbitControls.js"),
        ];
        for (text, name) in named {
            assert!(text.contains(&format!("/dashboard/{name}")), "{name} is not named");
            assert!(asset(name).is_some(), "{name}");
        }
        assert!(asset("../mod.rs").is_none());
        assert_eq!(asset("app.js").unwrap().content_type, JS);
    }

    #[test]
    fn etags_follow_the_bytes() {
        // FNV-1a of the empty input is its offset basis.
        assert_eq!(etag(b""), "\"cbf29ce484222325\"");
        assert_eq!(etag(b"a"), "\"af63dc4c8601ec8c\"");
        assert_ne!(etag(b"ab"), etag(b"ba"));
    }

    #[test]
    fn if_none_match_lists_are_read() {
        let tag = "\"00ff\"";
        assert!(none_match("\"00ff\"", tag));
        assert!(none_match("\"1\", W/\"00ff\"", tag));
        assert!(none_match("*", tag));
        assert!(!none_match("\"00fe\"", tag));
        assert!(!none_match("", tag));
    }
}
