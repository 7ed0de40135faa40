//! A minimal WebDriver client for Debian's headless Chromium (through chromedriver):
//! enough to open the dashboard, run a script in it, wait for it to settle and take
//! a screenshot. The dashboard bench and the dashboard's tests (`tests/it/`, which
//! include this file) share it, with the one-request HTTP/1.1 exchange they talk to
//! servers with and a running `crosswatch serve`.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

/// One HTTP/1.1 exchange over a new connection: (status, head, body). Status 0 when
/// the server closed the connection without an answer. The body ends at its
/// `Content-Length` when there is one (a server may keep the connection open), else
/// where the server closes it.
pub fn exchange(addr: SocketAddr, request: &[u8]) -> (u16, String, Vec<u8>) {
    exchange_within(addr, request, Duration::from_secs(120))
}

/// [`exchange`], each read waiting at most `timeout`.
pub fn exchange_within(
    addr: SocketAddr,
    request: &[u8],
    timeout: Duration,
) -> (u16, String, Vec<u8>) {
    let Ok(mut s) = TcpStream::connect(addr) else {
        return (0, String::new(), Vec::new());
    };
    let _ = s.set_read_timeout(Some(timeout));
    let _ = s.write_all(request);
    let mut raw = Vec::new();
    let mut buf = [0u8; 65536];
    let mut split = None;
    loop {
        if let Some(at) = split {
            let head = String::from_utf8_lossy(&raw[..at]).to_ascii_lowercase();
            let length = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length:"))
                .and_then(|v| v.trim().parse::<usize>().ok());
            if length.is_some_and(|n| raw.len() >= at + 4 + n) {
                break;
            }
        }
        match s.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
        }
        if split.is_none() {
            split = raw.windows(4).position(|w| w == b"\r\n\r\n");
        }
    }
    let Some(split) = split else {
        return (0, String::new(), raw);
    };
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut body = raw[split + 4..].to_vec();
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body);
    }
    (status, head, body)
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = b.windows(2).position(|w| w == b"\r\n") {
        let n = usize::from_str_radix(String::from_utf8_lossy(&b[..eol]).trim(), 16).unwrap_or(0);
        if n == 0 || b.len() < eol + 2 + n {
            break;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + n]);
        b = &b[(eol + 4 + n).min(b.len())..];
    }
    out
}

/// `GET target` with extra header lines.
pub fn get(addr: SocketAddr, target: &str, headers: &[&str]) -> (u16, String, Vec<u8>) {
    let mut req = format!("GET {target} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for h in headers {
        req += h;
        req += "\r\n";
    }
    req += "\r\n";
    exchange(addr, req.as_bytes())
}

/// A running `crosswatch serve` on a free loopback port, stopped when dropped.
pub struct ServeProcess {
    child: Child,
    pub addr: SocketAddr,
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `CROSSWATCH --store STORE serve --bind 127.0.0.1:0 EXTRA…` and reads the
/// address it printed.
pub fn start_serve(crosswatch: &Path, store: &Path, extra: &[&str]) -> Result<ServeProcess> {
    let mut child = Command::new(crosswatch)
        .arg("--store")
        .arg(store)
        .args(["serve", "--bind", "127.0.0.1:0"])
        .args(extra)
        .env_remove("CROSSWATCH_STORE")
        .env_remove("CROSSWATCH_SERVE_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {} serve", crosswatch.display()))?;
    let mut out = child.stdout.take().context("serve's stdout")?;
    let mut line = Vec::new();
    let mut byte = [0u8; 1];
    while out.read(&mut byte)? == 1 && byte[0] != b'\n' {
        line.push(byte[0]);
    }
    let line = String::from_utf8_lossy(&line).into_owned();
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .and_then(|a| a.parse().ok())
        .with_context(|| format!("serve did not print its address: {line:?}"))?;
    Ok(ServeProcess { child, addr })
}

/// A chromedriver process and one headless Chromium session, ended when dropped.
pub struct Driver {
    child: Child,
    addr: SocketAddr,
    session: String,
    profile: PathBuf,
}

impl Drop for Driver {
    fn drop(&mut self) {
        // Chromedriver closes the browser when the session ends (asked briefly: it
        // may keep the connection open); then chromedriver itself is ended.
        let req = format!(
            "DELETE /session/{} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            self.session, self.addr
        );
        let _ = exchange_within(self.addr, req.as_bytes(), Duration::from_secs(10));
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.profile);
    }
}

/// `var`'s path, or `default`; an error naming what installs it when missing.
fn program(var: &str, default: &str) -> Result<PathBuf> {
    let path = PathBuf::from(std::env::var(var).unwrap_or_else(|_| default.to_owned()));
    if !path.exists() {
        bail!(
            "{} is missing: scripts/setup.sh installs Debian's chromium and chromium-driver (or set {var})",
            path.display()
        );
    }
    Ok(path)
}

fn http(addr: SocketAddr, method: &str, path: &str, body: Option<&Value>) -> Result<Value> {
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let (status, _, reply) = exchange(addr, req.as_bytes());
    if status != 200 {
        bail!(
            "webdriver {method} {path}: {status} {}",
            String::from_utf8_lossy(&reply)
        );
    }
    let v: Value = serde_json::from_slice(&reply).context("webdriver answered non-JSON")?;
    Ok(v["value"].clone())
}

impl Driver {
    /// Starts chromedriver on a free port and a headless Chromium session
    /// (`CROSSWATCH_CHROMEDRIVER`, `CROSSWATCH_CHROMIUM` override the Debian paths).
    pub fn start() -> Result<Driver> {
        let chromedriver = program("CROSSWATCH_CHROMEDRIVER", "/usr/bin/chromedriver")?;
        let chromium = program("CROSSWATCH_CHROMIUM", "/usr/bin/chromium")?;
        let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let child = Command::new(&chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", chromedriver.display()))?;
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse()?;
        let profile =
            std::env::temp_dir().join(format!("crosswatch-chromium-{}-{port}", std::process::id()));
        let mut driver = Driver {
            child,
            addr,
            session: String::new(),
            profile,
        };
        let t0 = Instant::now();
        while get(addr, "/status", &[]).0 != 200 {
            if t0.elapsed() > Duration::from_secs(30) {
                bail!("chromedriver did not answer on {addr} within 30 s");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({ "capabilities": { "alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chromium,
                // Headless, and nothing that reaches for the network.
                "args": [
                    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                    "--no-first-run", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync",
                    "--disable-dev-shm-usage", "--window-size=1400,1100",
                    format!("--user-data-dir={}", driver.profile.display()),
                ],
            },
        }}});
        let v = http(addr, "POST", "/session", Some(&caps))?;
        driver.session = v["sessionId"]
            .as_str()
            .context("chromedriver gave no session id")?
            .to_owned();
        Ok(driver)
    }

    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> Result<Value> {
        http(
            self.addr,
            method,
            &format!("/session/{}{path}", self.session),
            body,
        )
    }

    pub fn goto(&self, url: &str) -> Result<()> {
        self.call("POST", "/url", Some(&json!({ "url": url })))?;
        Ok(())
    }

    /// Runs `script` (a function body) in the page and returns its value.
    pub fn js(&self, script: &str) -> Result<Value> {
        self.call(
            "POST",
            "/execute/sync",
            Some(&json!({ "script": script, "args": [] })),
        )
    }

    /// Waits until the dashboard finished what it asked the API for
    /// (`body[data-loading=false]`); an error when the page shows one.
    pub fn settle(&self) -> Result<()> {
        let t0 = Instant::now();
        // A change starts loading at once; give it a moment to begin.
        std::thread::sleep(Duration::from_millis(150));
        loop {
            if self.js("return document.body.dataset.loading")? == "false" {
                let error = self.js(
                    "const s = document.getElementById('status'); return s.className === 'error' ? s.textContent : ''",
                )?;
                if error != "" {
                    bail!("the page shows an error: {error}");
                }
                return Ok(());
            }
            if t0.elapsed() > Duration::from_secs(120) {
                bail!("the page did not finish loading within 120 s");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sets a filter control's value, fires its `change`, and waits for the page.
    #[allow(dead_code, reason = "the browser test uses it (tests/it/browser.rs)")]
    pub fn set(&self, id: &str, value: &str) -> Result<()> {
        self.js(&format!(
            "const e = document.getElementById({id:?}); e.value = {value:?}; e.dispatchEvent(new Event('change'));"
        ))?;
        self.settle()
    }

    /// Saves a PNG of the window.
    #[allow(dead_code, reason = "the browser test uses it (tests/it/browser.rs)")]
    pub fn screenshot(&self, path: &Path) -> Result<()> {
        let b64 = self.call("GET", "/screenshot", None)?;
        let png = base64_decode(b64.as_str().context("a base64 screenshot")?);
        if !png.starts_with(b"\x89PNG") {
            bail!("the screenshot is not a PNG");
        }
        std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))
    }
}

#[allow(dead_code, reason = "for screenshots, which the browser test takes")]
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(text.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for v in text.bytes().filter_map(value) {
        acc = ((acc << 6) | v) & 0xFFFF;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}
