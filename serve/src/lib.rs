//! `crosswatch serve`: a read-only web app over a store, for planners.
//!
//! One page (embedded in the binary: [`assets`]) with five tabs — overview, counts,
//! safety, formula versions, data — draws everything from a JSON API ([`api`],
//! documented in `docs/dashboard.md`) that a BI tool can call too. Every endpoint is
//! a fixed query over the derived views; a request only chooses among validated
//! values (a known site, a class, a date, a derived formula version, a listed sort
//! column), never a path or SQL text ([`params`]).
//!
//! Security: the server binds loopback unless told otherwise; any other address
//! needs a token, which every request then carries (`Authorization: Bearer`, or the
//! cookie the page sets from `/?token=`). No endpoint writes: the server only
//! answers GET and HEAD, bodies are refused, and request lines and headers are
//! bounded. The one exception is `--allow-derive`: then `POST /api/derive` derives
//! a formula version (the binary's derive job, [`Deriver`]), with a JSON body of at
//! most [`MAX_DERIVE_BODY_BYTES`], the process's CSRF token in `X-CSRF-Token`, an
//! `Origin` (when sent) of the server itself, and — without a token — a loopback
//! `Host` (no DNS rebinding).

mod api;
mod assets;
mod error;
mod params;
mod sql;
mod state;
mod video;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};

pub use error::{Result, ServeError};
pub use state::{AppState, StoreOpener};

/// Longest accepted request target (path and query), bytes.
pub const MAX_URI_BYTES: usize = 2048;
/// Most header bytes (names and values) a request may carry. Beyond its own
/// buffer (about 400 KiB), the HTTP server closes the connection first.
pub const MAX_HEADER_BYTES: usize = 16 * 1024;

/// Largest body `POST /api/derive` accepts, bytes.
pub const MAX_DERIVE_BODY_BYTES: usize = 16 * 1024;
/// The one path that takes a POST (with `--allow-derive`).
pub const DERIVE_PATH: &str = "/api/derive";
/// The request header that carries the CSRF token.
pub const CSRF_HEADER: &str = "x-csrf-token";

/// How `crosswatch serve` runs.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub bind: SocketAddr,
    /// Required unless `bind` is a loopback address.
    pub token: Option<String>,
    /// Site geometry files (zones, count lines) to draw on the overview, by site.
    pub site_files: Vec<PathBuf>,
    /// Folders where recordings that moved since their ingest are looked for (by
    /// file name) for the encounters' stills.
    pub video_dirs: Vec<PathBuf>,
    /// Whether the page may derive a formula version (`POST /api/derive`).
    pub allow_derive: bool,
}

/// A derivation the page asks for: as `crosswatch derive --set KEY=VALUE…
/// [--from-defaults] [--site FILE]`.
#[derive(Debug, Clone)]
pub struct DeriveCall {
    pub set: Vec<String>,
    pub from_defaults: bool,
    pub site: Option<crosswatch_geometry::SiteGeometry>,
}

/// What a derivation did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DeriveDone {
    pub formula_version: i64,
    pub new_formula_set: bool,
    pub up_to_date: bool,
    pub partitions_derived: usize,
    pub partitions: usize,
}

/// Runs a derivation (the binary's derive job); called on a worker thread that may
/// block, inside the server's runtime.
pub type Deriver =
    Box<dyn Fn(&DeriveCall) -> std::result::Result<DeriveDone, String> + Send + Sync>;

impl ServeOptions {
    /// Refuses a non-loopback address without a token, and an empty token.
    pub fn check(&self) -> Result<()> {
        match &self.token {
            Some(t) if t.len() < 16 => Err(ServeError::Request(
                "--token: use at least 16 characters (a random string)".into(),
            )),
            Some(t)
                if !t
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"-_.~".contains(&b)) =>
            {
                Err(ServeError::Request(
                    "--token: only letters, digits and - _ . ~ (it travels in a URL and a cookie)"
                        .into(),
                ))
            }
            Some(_) => Ok(()),
            None if self.bind.ip().is_loopback() => Ok(()),
            None => Err(ServeError::Request(format!(
                "--bind {}: not a loopback address, so the dashboard needs --token \
                 (or CROSSWATCH_SERVE_TOKEN); anyone who can reach it could read the store",
                self.bind
            ))),
        }
    }
}

/// The dashboard's routes over `state`.
pub fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .merge(api::routes())
        .merge(assets::routes())
        .layer(middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

/// Binds `options.bind` and serves until the process is stopped. `on_bound` gets
/// the bound address (the port when `bind` asked for port 0) before the first
/// request is accepted.
pub async fn serve(
    state: Arc<AppState>,
    options: &ServeOptions,
    on_bound: impl FnOnce(SocketAddr),
) -> Result<()> {
    options.check()?;
    let bind = options.bind;
    let listener = tokio::net::TcpListener::bind(bind)
        .await
        .map_err(|source| ServeError::Bind {
            addr: bind.to_string(),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| ServeError::Bind {
        addr: bind.to_string(),
        source,
    })?;
    on_bound(addr);
    axum::serve(listener, router(state))
        .with_graceful_shutdown(async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await
        .map_err(|source| ServeError::Bind {
            addr: addr.to_string(),
            source,
        })
}

/// Every request passes here first: only GET and HEAD, no body, a bounded target
/// and headers,
/// the token when one is set; responses get headers that keep the page to itself.
async fn guard(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let derive_post = request.method() == Method::POST && request.uri().path() == DERIVE_PATH;
    if derive_post && state.csrf_token().is_none() {
        return refuse(
            StatusCode::METHOD_NOT_ALLOWED,
            "the dashboard is read-only: start it with --allow-derive to derive from the page",
        );
    }
    if !derive_post && !matches!(*request.method(), Method::GET | Method::HEAD) {
        return refuse(
            StatusCode::METHOD_NOT_ALLOWED,
            "the dashboard is read-only: only GET and HEAD",
        );
    }
    let uri_len = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if uri_len > MAX_URI_BYTES {
        return refuse(
            StatusCode::URI_TOO_LONG,
            &format!("request target of {uri_len} bytes (at most {MAX_URI_BYTES})"),
        );
    }
    let header_bytes: usize = request
        .headers()
        .iter()
        .map(|(k, v)| k.as_str().len() + v.len())
        .sum();
    if header_bytes > MAX_HEADER_BYTES {
        return refuse(
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            &format!("{header_bytes} bytes of headers (at most {MAX_HEADER_BYTES})"),
        );
    }
    let has_body = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .is_some_and(|v| v.as_bytes() != b"0")
        || request.headers().contains_key(header::TRANSFER_ENCODING);
    if has_body && !derive_post {
        return refuse(StatusCode::PAYLOAD_TOO_LARGE, "requests carry no body here");
    }
    let mut set_cookie = None;
    if let Some(token) = state.token() {
        let from_query = request.uri().path() == "/"
            && query_token(request.uri().query()).is_some_and(|t| same(t.as_bytes(), token));
        if from_query {
            set_cookie = Some(format!(
                "{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/"
            ));
        } else if !presented(request.headers(), token) {
            return refuse(
                StatusCode::UNAUTHORIZED,
                "this dashboard needs its token: open /?token=… or send Authorization: Bearer …",
            );
        }
    }
    if derive_post && let Err(refusal) = derive_request_ok(&state, request.headers()) {
        return refusal;
    }
    let mut response = next.run(request).await;
    let h = response.headers_mut();
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; frame-ancestors 'none'",
        ),
    );
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Some(cookie) = set_cookie.and_then(|c| HeaderValue::from_str(&c).ok()) {
        h.insert(header::SET_COOKIE, cookie);
    }
    response
}

const COOKIE: &str = "crosswatch_token";

/// The checks of `POST /api/derive` beyond the token: a JSON body of known, bounded
/// length, the CSRF token, a same-origin `Origin`, and a loopback `Host` when the
/// server has no token.
fn derive_request_ok(state: &AppState, headers: &HeaderMap) -> std::result::Result<(), Response> {
    let text = |name: header::HeaderName| headers.get(name).and_then(|v| v.to_str().ok());
    if headers.contains_key(header::TRANSFER_ENCODING) {
        return Err(refuse(
            StatusCode::LENGTH_REQUIRED,
            "POST /api/derive: send Content-Length (no chunked bodies)",
        ));
    }
    match text(header::CONTENT_LENGTH).map(str::parse::<usize>) {
        Some(Ok(n)) if n <= MAX_DERIVE_BODY_BYTES => {}
        Some(Ok(n)) => {
            return Err(refuse(
                StatusCode::PAYLOAD_TOO_LARGE,
                &format!("POST /api/derive: a body of {n} bytes (at most {MAX_DERIVE_BODY_BYTES})"),
            ));
        }
        _ => {
            return Err(refuse(
                StatusCode::LENGTH_REQUIRED,
                "POST /api/derive: send Content-Length",
            ));
        }
    }
    let forbidden = |why: &str| {
        Err(refuse(
            StatusCode::FORBIDDEN,
            &format!("POST /api/derive: {why}"),
        ))
    };
    let json = text(header::CONTENT_TYPE).is_some_and(|t| {
        t.split(';')
            .next()
            .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"))
    });
    if !json {
        return forbidden("the body must be Content-Type: application/json");
    }
    let csrf = state.csrf_token().unwrap_or_default();
    let presented = headers
        .get(CSRF_HEADER)
        .is_some_and(|v| same(v.as_bytes(), csrf));
    if !presented {
        return forbidden("missing or wrong X-CSRF-Token (the page gets it from /api/versions)");
    }
    let Some(host) = text(header::HOST) else {
        return forbidden("no Host header");
    };
    if let Some(origin) = text(header::ORIGIN)
        && !origin.eq_ignore_ascii_case(&format!("http://{host}"))
    {
        return forbidden(&format!(
            "Origin {origin} is not this server (http://{host})"
        ));
    }
    if state.token().is_none() && !loopback_host(host) {
        return forbidden(&format!(
            "Host {host:?} is not a loopback address (a loopback dashboard without --token derives only for 127.0.0.1, [::1] or localhost)"
        ));
    }
    Ok(())
}

/// Whether a `Host` header names a loopback address (with or without a port).
fn loopback_host(host: &str) -> bool {
    let name = if let Some(rest) = host.strip_prefix('[') {
        rest.split(']').next().unwrap_or_default()
    } else {
        host.rsplit_once(':').map_or(host, |(name, _)| name)
    };
    name.eq_ignore_ascii_case("localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

fn refuse(status: StatusCode, message: &str) -> Response {
    (status, axum::Json(serde_json::json!({ "error": message }))).into_response()
}

/// Equal bytes, compared in time independent of where they differ.
fn same(a: &[u8], b: &str) -> bool {
    let b = b.as_bytes();
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn query_token(query: Option<&str>) -> Option<&str> {
    query?.split('&').find_map(|kv| kv.strip_prefix("token="))
}

/// Whether the request carries `token` as a bearer token or in the cookie.
fn presented(headers: &HeaderMap, token: &str) -> bool {
    let bearer = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .is_some_and(|t| same(t.as_bytes(), token));
    let cookie = headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().strip_prefix(COOKIE)?.strip_prefix('='))
        .any(|t| same(t.as_bytes(), token));
    bearer || cookie
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_loopback_address_needs_a_token() {
        let options = |bind: &str, token: Option<&str>| ServeOptions {
            bind: bind.parse().unwrap(),
            token: token.map(str::to_owned),
            site_files: Vec::new(),
            video_dirs: Vec::new(),
            allow_derive: false,
        };
        assert!(options("127.0.0.1:8080", None).check().is_ok());
        assert!(options("[::1]:8080", None).check().is_ok());
        let err = options("0.0.0.0:8080", None).check().unwrap_err();
        assert!(err.to_string().contains("--token"), "{err}");
        assert!(options("0.0.0.0:8080", Some("short")).check().is_err());
        assert!(
            options("0.0.0.0:8080", Some("a-long-random-token-123"))
                .check()
                .is_ok()
        );
    }

    #[test]
    fn tokens_are_found_in_the_header_or_the_cookie() {
        let token = "a-long-random-token-123";
        let mut h = HeaderMap::new();
        assert!(!presented(&h, token));
        h.insert(header::AUTHORIZATION, "Bearer nope".parse().unwrap());
        assert!(!presented(&h, token));
        h.insert(
            header::AUTHORIZATION,
            format!("Bearer {token}").parse().unwrap(),
        );
        assert!(presented(&h, token));
        let mut h = HeaderMap::new();
        h.insert(
            header::COOKIE,
            format!("a=b; {COOKIE}={token}").parse().unwrap(),
        );
        assert!(presented(&h, token));
        assert_eq!(query_token(Some("x=1&token=abc")), Some("abc"));
        assert!(!same(b"abc", "abd"));
        assert!(!same(b"ab", "abc"));
    }

    #[test]
    fn only_loopback_hosts_are_loopback() {
        for host in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "localhost:80",
            "[::1]:8080",
            "[::1]",
            "127.3.4.5:1",
        ] {
            assert!(loopback_host(host), "{host}");
        }
        for host in [
            "evil.example",
            "evil.example:8080",
            "10.0.0.1:8080",
            "[::2]:80",
            "localhost.evil:80",
            "",
        ] {
            assert!(!loopback_host(host), "{host}");
        }
    }
}
