//! `crosswatch serve` over a PETS store, through real HTTP on a loopback port: every
//! endpoint's numbers equal the SQL of `crosswatch query`; the server refuses writes,
//! path traversal, oversized and malformed requests, and requests without its token.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::webdriver::{ServeProcess, exchange, get, start_serve};
use crate::*;

/// Starts `crosswatch serve` on a free loopback port with `extra` arguments.
pub fn start(store: &Path, extra: &[&str]) -> ServeProcess {
    start_serve(Path::new(env!("CARGO_BIN_EXE_crosswatch")), store, extra)
        .expect("crosswatch serve starts")
}

/// GET `target`, expecting 200 and JSON.
pub fn json(addr: SocketAddr, target: &str) -> Value {
    let (status, head, body) = get(addr, target, &[]);
    assert_eq!(
        status,
        200,
        "{target}: {head}\n{}",
        String::from_utf8_lossy(&body)
    );
    serde_json::from_slice(&body).unwrap_or_else(|e| panic!("{target}: not JSON: {e}"))
}

/// A PETS store with two formula versions (v2: approaching-only TTC), both with the
/// site views of `examples/pets2009/site.toml`.
pub fn pets_store(dir: &Path) -> (PathBuf, PathBuf) {
    let store = dir.join("store");
    import_pets(&store, "2009-03-31T12:00:00Z");
    let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/pets2009/site.toml");
    let site_arg = site.to_str().unwrap();
    ok(&crosswatch(&store, &["derive", "--site", site_arg]));
    ok(&crosswatch(
        &store,
        &[
            "derive",
            "--site",
            site_arg,
            "--set",
            "ttc.approaching_only=true",
        ],
    ));
    (store, site)
}

/// The rows of a JSON array, each as the listed fields (numbers compared as JSON).
fn pick(rows: &Value, fields: &[&str]) -> Vec<Vec<Value>> {
    rows.as_array()
        .unwrap_or_else(|| panic!("an array: {rows}"))
        .iter()
        .map(|r| fields.iter().map(|f| r[*f].clone()).collect())
        .collect()
}

fn sql_rows(store: &Path, sql: &str, fields: &[&str]) -> Vec<Vec<Value>> {
    pick(&Value::Array(query_json(store, sql)), fields)
}

#[test]
fn every_endpoint_equals_its_sql_on_the_pets_store() {
    let dir = tempfile::tempdir().unwrap();
    let (store, site) = pets_store(dir.path());
    let server = start(&store, &["--site", site.to_str().unwrap()]);
    let a = server.addr;

    // Sites: users and observations of the whole record.
    let sites = json(a, "/api/sites");
    assert_eq!(sites["formula_versions"], serde_json::json!([1, 2]));
    assert_eq!(sites["newest_version"], 2);
    let s = &sites["sites"][0];
    assert_eq!(s["site"], "pets2009");
    assert_eq!(s["has_geometry"], true);
    let totals = query_json(
        &store,
        "SELECT count(DISTINCT object_id) AS users, count(*) AS observations FROM positions",
    );
    assert_eq!(s["users"], totals[0]["users"]);
    assert_eq!(s["observations"], totals[0]["observations"]);
    assert_eq!(s["first_date"], "2009-03-31");

    // Counts, per class, for a whole-day period and none.
    for (class, period) in [("", ""), ("pedestrian", "&from=2009-03-31&to=2009-03-31")] {
        let got = json(
            a,
            &format!("/api/counts?site=pets2009&class={class}{period}"),
        );
        let filter = if class.is_empty() {
            "TRUE".to_owned()
        } else {
            format!("class = '{class}'")
        };
        let want = sql_rows(
            &store,
            &format!(
                "SELECT interval_start_s, class, users, observations FROM counts \
                 WHERE site = 'pets2009' AND {filter} ORDER BY interval_start_s, class"
            ),
            &["interval_start_s", "class", "users", "observations"],
        );
        assert!(!want.is_empty());
        assert_eq!(
            pick(
                &got["rows"],
                &["interval_start_s", "class", "users", "observations"]
            ),
            want,
            "{class}"
        );
    }
    let later = json(a, "/api/counts?site=pets2009&from=2009-04-01");
    assert_eq!(
        later["rows"],
        serde_json::json!([]),
        "no counts after the day"
    );

    // The pyramid of each version.
    for version in [1, 2] {
        let got = json(a, &format!("/api/pyramid?site=pets2009&version={version}"));
        let want = query_json(
            &store,
            &format!(
                "SELECT level, count(*) AS n FROM encounters_all WHERE formula_version = {version} GROUP BY level"
            ),
        );
        for level in got["levels"].as_array().unwrap() {
            let expected = want
                .iter()
                .find(|w| w["level"] == level["level"])
                .map_or(0, |w| w["n"].as_i64().unwrap());
            assert_eq!(level["encounters"], expected, "v{version} {level}");
        }
        let shown: i64 = got["levels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["encounters"].as_i64().unwrap())
            .sum();
        let all: i64 = want.iter().map(|w| w["n"].as_i64().unwrap()).sum();
        assert_eq!(shown, all, "every encounter is on a level");
    }

    // Encounters: the lowest TTCs first, the total, a class filter.
    let got = json(
        a,
        "/api/encounters?site=pets2009&sort=min_ttc_s&order=asc&limit=7",
    );
    let want = sql_rows(
        &store,
        "SELECT object_a, object_b, min_ttc_s, level FROM encounters \
         ORDER BY min_ttc_s ASC NULLS LAST, first_t_s, object_a, object_b LIMIT 7",
        &["object_a", "object_b", "min_ttc_s", "level"],
    );
    assert_eq!(
        pick(
            &got["rows"],
            &["object_a", "object_b", "min_ttc_s", "level"]
        ),
        want
    );
    let n = query_json(&store, "SELECT count(*) AS n FROM encounters");
    assert_eq!(got["total"], n[0]["n"]);
    let high = json(a, "/api/encounters?site=pets2009&level=high&limit=0");
    let n = query_json(
        &store,
        "SELECT count(*) AS n FROM encounters WHERE level = 'high'",
    );
    assert_eq!(high["total"], n[0]["n"]);

    // Turning movements and conflicts (site views).
    let tmc = json(a, "/api/tmc?site=pets2009");
    assert_eq!(tmc["available"], true);
    let want = sql_rows(
        &store,
        "SELECT approach, class, sum(\"left\") AS l, sum(through) AS t, sum(\"right\") AS r, sum(u_turn) AS u \
         FROM tmc WHERE site = 'pets2009' GROUP BY approach, class ORDER BY approach, class",
        &["approach", "class", "l", "t", "r", "u"],
    );
    assert!(!want.is_empty(), "the PETS walkers make turning movements");
    assert_eq!(
        pick(
            &tmc["rows"],
            &["approach", "class", "left", "through", "right", "u_turn"]
        ),
        want
    );
    let conflicts = json(a, "/api/conflicts?site=pets2009");
    let want = sql_rows(
        &store,
        "SELECT type, severity, count(*) AS n FROM conflicts GROUP BY type, severity ORDER BY type, severity",
        &["type", "severity", "n"],
    );
    assert_eq!(
        pick(&conflicts["by_type"], &["type", "severity", "conflicts"]),
        want
    );

    // The overview: the day's grid and the trajectories.
    let overview = json(a, "/api/overview?site=pets2009&class=pedestrian");
    let want = query_json(
        &store,
        "SELECT count(*) AS cells, sum(users) AS users FROM occupancy_grid WHERE class = 'pedestrian'",
    );
    let cells = overview["cells"].as_array().unwrap();
    assert_eq!(cells.len() as i64, want[0]["cells"].as_i64().unwrap());
    let users: i64 = cells.iter().map(|c| c[2].as_i64().unwrap()).sum();
    assert_eq!(users, want[0]["users"].as_i64().unwrap());
    assert_eq!(overview["trajectories"].as_array().unwrap().len(), 19);
    assert!(overview["zones"].as_array().unwrap().len() >= 4);

    // Formula versions: what `report compare` says.
    let got = json(
        a,
        "/api/compare?from_version=1&to_version=2&site=pets2009&movers=5",
    );
    let cli = ok(&crosswatch(
        &store,
        &[
            "report",
            "compare",
            "--from-version",
            "1",
            "--to-version",
            "2",
            "--site",
            "pets2009",
            "--movers",
            "5",
            "--format",
            "json",
        ],
    ));
    let want: Value = serde_json::from_str(&cli).unwrap();
    assert_eq!(got, want);

    // Data: runs, health, downloads.
    let runs = json(a, "/api/runs");
    let want = query_json(&store, "SELECT run_id, status FROM runs ORDER BY run_id");
    assert_eq!(
        pick(&runs["runs"], &["run_id", "status"]),
        pick(&Value::Array(want), &["run_id", "status"])
    );
    assert!(runs["runs"][0]["first_t_s"].as_f64().unwrap() > 1.2e9);
    let health = json(a, "/api/health");
    assert_eq!(health["ok"], true, "{health}");
    let (status, head, csv) = get(a, "/api/download/counts.csv?site=pets2009", &[]);
    assert_eq!(status, 200, "{head}");
    let lines = String::from_utf8(csv).unwrap();
    let n = query_json(&store, "SELECT count(*) AS n FROM counts");
    assert_eq!(
        lines.lines().count() as i64 - 1,
        n[0]["n"].as_i64().unwrap()
    );
    let (status, _, parquet) = get(a, "/api/download/positions.parquet", &[]);
    assert_eq!(status, 200);
    assert!(parquet.starts_with(b"PAR1") && parquet.ends_with(b"PAR1"));

    // The page and its files.
    for (path, kind) in [
        ("/", "text/html"),
        ("/assets/app.js", "text/javascript"),
        ("/assets/style.css", "text/css"),
    ] {
        let (status, head, _) = get(a, path, &[]);
        assert_eq!(status, 200, "{path}");
        assert!(head.to_ascii_lowercase().contains(kind), "{path}: {head}");
    }
}

#[test]
fn the_server_refuses_writes_traversal_oversized_and_malformed_requests() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    import_pets(&store, "2009-03-31T12:00:00Z");
    ok(&crosswatch(&store, &["derive"]));
    let server = start(&store, &[]);
    let a = server.addr;

    // No writes: only GET and HEAD.
    for method in ["POST", "PUT", "DELETE", "PATCH"] {
        let req = format!(
            "{method} /api/sites HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: 2\r\n\r\n{{}}"
        );
        let (status, _, _) = exchange(a, req.as_bytes());
        assert_eq!(status, 405, "{method}");
    }
    // Path traversal: nothing outside the fixed routes, whatever the encoding.
    for target in [
        "/assets/../../../etc/passwd",
        "/%2e%2e/%2e%2e/etc/passwd",
        "/assets/..%2f..%2flog.sqlite",
        "/api/download/..%2flog.sqlite",
        "/api/download/log.sqlite",
        "/api/download/..%2F..%2Fetc%2Fpasswd.parquet",
        "/log.sqlite",
    ] {
        let (status, _, body) = get(a, target, &[]);
        assert!(
            status == 404 || status == 400,
            "{target}: {status} {}",
            String::from_utf8_lossy(&body)
        );
        assert!(!body.starts_with(b"SQLite format"), "{target}");
        assert!(
            !String::from_utf8_lossy(&body).contains("root:"),
            "{target}"
        );
    }
    // Oversized: a long target, a body, a huge header.
    let long = format!("/api/counts?site={}", "a".repeat(3000));
    assert_eq!(get(a, &long, &[]).0, 414);
    let req =
        "GET /api/sites HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: 5\r\n\r\nhello";
    assert_eq!(exchange(a, req.as_bytes()).0, 413);
    let big = format!("X-Filler: {}", "b".repeat(20_000));
    assert_eq!(get(a, "/api/sites", &[&big]).0, 431);
    // Beyond the HTTP server's own buffer the connection is closed unanswered.
    let huge = format!("X-Filler: {}", "b".repeat(1_000_000));
    let (status, _, _) = get(a, "/api/sites", &[&huge]);
    assert!(status == 431 || status == 0 || status == 400, "{status}");
    // Malformed requests and parameters: clear errors naming what is wrong.
    let (status, _, _) = exchange(a, b"THIS IS NOT HTTP\r\n\r\n");
    assert!(status == 400 || status == 0, "{status}");
    for (target, status, says) in [
        ("/api/counts?site=nowhere", 404, "nowhere"),
        ("/api/counts", 400, "site"),
        ("/api/counts?site=pets2009&from=2009-13-01", 400, "from"),
        ("/api/counts?site=pets2009&colour=red", 400, "colour"),
        ("/api/counts?site=pets2009&class=tram", 400, "class"),
        ("/api/counts?site=pets2009&version=9", 400, "version"),
        ("/api/encounters?site=pets2009&sort=1;DROP", 400, "sort"),
        ("/api/encounters?site=pets2009&limit=99999999", 400, "limit"),
        (
            "/api/counts?site=pets2009%27%20OR%20%271%27=%271",
            404,
            "not in the store",
        ),
        // A broken percent-escape is kept as written, and named.
        ("/api/counts?site=%ZZ", 404, "%ZZ"),
        ("/api/nothing", 404, "no such"),
    ] {
        let (got, _, body) = get(a, target, &[]);
        let text = String::from_utf8_lossy(&body);
        assert_eq!(got, status, "{target}: {text}");
        let error: Value =
            serde_json::from_slice(&body).unwrap_or_else(|_| panic!("{target}: {text}"));
        assert!(
            error["error"].as_str().unwrap().contains(says),
            "{target}: {text}"
        );
    }
    // Still serving after all that.
    assert_eq!(json(a, "/api/sites")["sites"][0]["site"], "pets2009");
}

#[test]
fn a_token_guards_every_request_and_other_addresses_need_one() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    import_pets(&store, "2009-03-31T12:00:00Z");
    ok(&crosswatch(&store, &["derive"]));

    let out = crosswatch(&store, &["serve", "--bind", "0.0.0.0:0"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--token"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = crosswatch(&dir.path().join("none"), &["serve"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no store here"));
    assert!(!dir.path().join("none").exists(), "serve creates no store");

    let token = "test-token-0123456789";
    let server = start(&store, &["--token", token]);
    let a = server.addr;
    assert_eq!(get(a, "/api/sites", &[]).0, 401);
    assert_eq!(get(a, "/", &[]).0, 401);
    assert_eq!(
        get(
            a,
            "/api/sites",
            &["Authorization: Bearer wrong-token-0123456"]
        )
        .0,
        401
    );
    let bearer = format!("Authorization: Bearer {token}");
    assert_eq!(get(a, "/api/sites", &[&bearer]).0, 200);
    let (status, head, _) = get(a, &format!("/?token={token}"), &[]);
    assert_eq!(status, 200);
    let cookie = head
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .unwrap_or_else(|| panic!("the page sets its cookie: {head}"));
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"));
    let cookie = format!("Cookie: {}", cookie.split(';').next().unwrap());
    assert_eq!(get(a, "/api/sites", &[&cookie]).0, 200);
}
