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
    // A sample: the last user-days to begin, each drawn from its first to its last
    // position.
    let five = json(a, "/api/overview?site=pets2009&max_tracks=5");
    let want = sql_rows(
        &store,
        "SELECT t.object_id, p.first_x, p.last_x FROM \
           (SELECT run_key, object_id, first_t_s FROM track_days WHERE site = 'pets2009' \
            ORDER BY first_t_s DESC, run_key, object_id LIMIT 5) t \
         JOIN (SELECT run_key, object_id, first_value(x_m ORDER BY t_s) AS first_x, \
                      last_value(x_m ORDER BY t_s) AS last_x \
               FROM positions GROUP BY run_key, object_id) p \
           ON p.run_key = t.run_key AND p.object_id = t.object_id \
         ORDER BY t.run_key, t.object_id",
        &["object_id", "first_x", "last_x"],
    );
    let got: Vec<Vec<Value>> = five["trajectories"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let points = t["points"].as_array().unwrap();
            vec![
                t["object_id"].clone(),
                points[0][0].clone(),
                points[points.len() - 1][0].clone(),
            ]
        })
        .collect();
    assert_eq!(want.len(), 5);
    assert_eq!(got, want);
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

/// `POST /api/derive` with `body` and extra header lines.
fn post_derive(addr: SocketAddr, host: &str, headers: &[&str], body: &str) -> (u16, Value) {
    let mut req = format!(
        "POST /api/derive HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for h in headers {
        req += h;
        req += "\r\n";
    }
    req += "\r\n";
    req += body;
    let (status, head, body) = exchange(addr, req.as_bytes());
    let json = serde_json::from_slice(&body)
        .unwrap_or_else(|e| panic!("POST /api/derive: {head}: not JSON: {e}"));
    (status, json)
}

#[test]
fn the_page_derives_a_version_only_when_allowed_with_its_csrf_token() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    import_pets(&store, "2009-03-31T12:00:00Z");
    ok(&crosswatch(&store, &["derive"]));
    let json_type = "Content-Type: application/json";
    let body = r#"{"set": ["ttc.approaching_only=true"], "site": "pets2009"}"#;

    // Without --allow-derive: refused, no token offered, nothing appended.
    {
        let server = start(&store, &[]);
        let a = server.addr;
        let (status, e) = post_derive(a, &a.to_string(), &[json_type], body);
        assert_eq!(status, 405, "{e}");
        assert!(
            e["error"].as_str().unwrap().contains("--allow-derive"),
            "{e}"
        );
        let v = json(a, "/api/versions");
        assert_eq!(v["derive"]["allowed"], false);
        assert!(v["derive"]["csrf_token"].is_null());
    }
    assert_eq!(
        query_json(&store, "SELECT count(*) AS n FROM formula_sets")[0]["n"],
        1
    );

    let server = start(&store, &["--allow-derive"]);
    let a = server.addr;
    let host = a.to_string();
    let v = json(a, "/api/versions");
    assert_eq!(v["derive"]["allowed"], true);
    let csrf = v["derive"]["csrf_token"].as_str().unwrap().to_owned();
    assert!(csrf.len() >= 32, "{csrf}");
    let csrf_header = format!("X-CSRF-Token: {csrf}");

    // Each missing or wrong piece is refused, before anything runs.
    let refusals: [(&str, Vec<String>, &str, u16, &str); 7] = [
        (
            "no CSRF token",
            vec![json_type.into()],
            &host,
            403,
            "X-CSRF-Token",
        ),
        (
            "a wrong CSRF token",
            vec![json_type.into(), "X-CSRF-Token: 00".into()],
            &host,
            403,
            "X-CSRF-Token",
        ),
        (
            "a form body",
            vec![
                "Content-Type: application/x-www-form-urlencoded".into(),
                csrf_header.clone(),
            ],
            &host,
            403,
            "application/json",
        ),
        (
            "another origin",
            vec![
                json_type.into(),
                csrf_header.clone(),
                "Origin: http://evil.example".into(),
            ],
            &host,
            403,
            "Origin",
        ),
        (
            "a rebound host name",
            vec![json_type.into(), csrf_header.clone()],
            "evil.example:80",
            403,
            "loopback",
        ),
        (
            "an unknown key",
            vec![json_type.into(), csrf_header.clone()],
            &host,
            400,
            "ttc.nope",
        ),
        (
            "a bad value",
            vec![json_type.into(), csrf_header.clone()],
            &host,
            400,
            "risk.theta_s",
        ),
    ];
    for (what, headers, host, want, names) in refusals {
        let headers: Vec<&str> = headers.iter().map(String::as_str).collect();
        let body = match what {
            "an unknown key" => r#"{"set": ["ttc.nope=1"]}"#,
            "a bad value" => r#"{"set": ["risk.theta_s=fast"]}"#,
            _ => body,
        };
        let (status, e) = post_derive(a, host, &headers, body);
        assert_eq!(status, want, "{what}: {e}");
        assert!(e["error"].as_str().unwrap().contains(names), "{what}: {e}");
    }
    let big = format!(r#"{{"set": ["{}"]}}"#, "x".repeat(20_000));
    let (status, _) = post_derive(a, &host, &[json_type, &csrf_header], &big);
    assert_eq!(status, 413, "an oversized body");
    let (status, e) = post_derive(a, &host, &[json_type, &csrf_header], r#"{"sets": []}"#);
    assert_eq!(status, 400, "an unknown field: {e}");
    assert_eq!(
        query_json(&store, "SELECT count(*) AS n FROM formula_sets")[0]["n"],
        1,
        "nothing refused was appended"
    );

    // Allowed: a new version, the same one `crosswatch derive --set` makes.
    let (status, done) = post_derive(
        a,
        &host,
        &[json_type, &csrf_header, &format!("Origin: http://{host}")],
        body,
    );
    assert_eq!(status, 200, "{done}");
    assert_eq!(done["formula_version"], 2, "{done}");
    assert_eq!(done["new_formula_set"], true);
    assert!(done["partitions_derived"].as_u64().unwrap() >= 1, "{done}");
    assert_eq!(
        json(a, "/api/versions")["derived"],
        serde_json::json!([1, 2])
    );
    let pyramid = json(a, "/api/pyramid?site=pets2009&version=2");
    let levels = sql_rows(
        &store,
        "SELECT level, count(*) AS encounters FROM encounters_all WHERE formula_version = 2 \
         GROUP BY level ORDER BY level",
        &["level", "encounters"],
    );
    for row in levels {
        let shown = pyramid["levels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["level"] == row[0])
            .unwrap_or_else(|| panic!("{pyramid}"));
        assert_eq!(shown["encounters"], row[1], "{pyramid}");
    }
    let again = post_derive(a, &host, &[json_type, &csrf_header], body);
    assert_eq!(
        (again.0, &again.1["formula_version"], &again.1["up_to_date"]),
        (200, &serde_json::json!(2), &serde_json::json!(true))
    );
    drop(server);
    let cli = ok(&crosswatch(
        &store,
        &["derive", "--set", "ttc.approaching_only=true"],
    ));
    assert!(
        cli.contains("formula version 2 is already derived"),
        "the page's derivation is the CLI's: {cli}"
    );
}

/// GET `target`, expecting a refusal: its status and the error it names.
fn refused(addr: SocketAddr, target: &str) -> (u16, String) {
    let (status, head, body) = get(addr, target, &[]);
    let e: Value = serde_json::from_slice(&body)
        .unwrap_or_else(|e| panic!("{target}: {head}: not a JSON error: {e}"));
    let error = e["error"]
        .as_str()
        .unwrap_or_else(|| panic!("{target}: no error in {e}"))
        .to_owned();
    (status, error)
}

/// Rows of the log's own SQLite tables, as JSON objects.
fn log_rows(store: &Path, sql: &str) -> Vec<Value> {
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let mut stmt = conn.prepare(sql).unwrap();
    let names: Vec<String> = stmt.column_names().map(|n| n.to_string()).collect();
    stmt.query_map([], |r| {
        let mut row = serde_json::Map::new();
        for (i, n) in names.iter().enumerate() {
            let v = match r.get_ref(i)? {
                rusqlite::types::ValueRef::Integer(v) => Value::from(v),
                rusqlite::types::ValueRef::Real(v) => Value::from(v),
                rusqlite::types::ValueRef::Text(t) => {
                    Value::from(String::from_utf8_lossy(t).into_owned())
                }
                _ => Value::Null,
            };
            row.insert(n.clone(), v);
        }
        Ok(Value::Object(row))
    })
    .unwrap()
    .collect::<Result<_, _>>()
    .unwrap()
}

/// The pixel (B, G, R) at (x, y) of a decoded picture.
fn bgr(m: &opencv::core::Mat, x: i32, y: i32) -> [f64; 3] {
    use opencv::core::{MatTraitConst, Vec3b};
    let v = m.at_2d::<Vec3b>(y, x).unwrap();
    [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])]
}

#[test]
fn an_encounter_has_its_annotated_still_when_the_video_is_at_hand() {
    use opencv::core::MatTraitConst;
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let recorded = dir.path().join("recorded");
    let moved = dir.path().join("moved");
    let other = dir.path().join("other");
    for d in [&recorded, &moved, &other] {
        std::fs::create_dir(d).unwrap();
    }
    let video = recorded.join("cam1.avi");
    std::fs::copy(shared_data("video/vtest.avi"), &video).unwrap();
    let camera = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/pets2009/view001.toml");
    ok(&crosswatch(
        &store,
        &[
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--motion-only",
            "--max-frames",
            "150",
        ],
    ));
    ok(&crosswatch(&store, &["derive"]));
    let run_key = query_json(&store, "SELECT run_key FROM runs")[0]["run_key"]
        .as_str()
        .unwrap()
        .to_owned();

    let server = start(&store, &[]);
    let a = server.addr;
    let site = json(a, "/api/sites")["sites"][0]["site"]
        .as_str()
        .unwrap()
        .to_owned();
    let list = format!("/api/encounters?site={site}&sort=min_distance_m&limit=5");
    let e = json(a, &list);
    let rows = e["rows"].as_array().unwrap();
    assert!(!rows.is_empty(), "150 frames of PETS have encounters: {e}");
    let r = &rows[0];
    assert_eq!(r["run_key_a"], run_key.as_str());
    let t_s = r["still_t_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("a still is offered: {r}"));
    let want_t = r["min_ttc_t_s"]
        .as_f64()
        .or(r["min_distance_t_s"].as_f64())
        .unwrap();
    assert_eq!(t_s, want_t);
    let (oa, ob) = (
        r["object_a"].as_i64().unwrap(),
        r["object_b"].as_i64().unwrap(),
    );
    let target = format!("/api/still?run_key={run_key}&t_s={t_s}&a={oa}&b={ob}");
    let (status, head, png) = get(a, &target, &[]);
    assert_eq!(status, 200, "{head}\n{}", String::from_utf8_lossy(&png));
    assert!(head.contains("content-type: image/png"), "{head}");
    let still = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&png),
        opencv::imgcodecs::IMREAD_COLOR,
    )
    .unwrap();
    let band = still.rows() - 576;
    assert_eq!(still.cols(), 768);
    assert!(band > 0, "a caption band above the frame");
    // User a's box at that frame, from the log, is drawn bold in a's risk colour
    // (or b's, where b's box lies over it).
    let boxes = log_rows(
        &store,
        &format!(
            "SELECT object_id, left_px, top_px, height_px FROM track_points \
             WHERE object_id IN ({oa}, {ob}) AND abs(t_s - {t_s}) < 1e-6"
        ),
    );
    assert!(
        !boxes.is_empty(),
        "the pair is tracked at its moment's frame"
    );
    let level_of = |o: i64| -> Option<crosswatch_schema::RiskLevel> {
        query_json(
            &store,
            &format!(
                "SELECT level FROM risk WHERE object_id = {o} AND level IS NOT NULL \
                 ORDER BY abs(t_s - {t_s}) LIMIT 1"
            ),
        )
        .first()
        .and_then(|r| r["level"].as_str()?.parse().ok())
    };
    let colours = [
        crosswatch_report::level_bgr(level_of(oa)),
        crosswatch_report::level_bgr(level_of(ob)),
    ];
    let mut checked = 0;
    for b in &boxes {
        let x = b["left_px"].as_f64().unwrap().round() as i32 + 1;
        let y =
            (b["top_px"].as_f64().unwrap() + b["height_px"].as_f64().unwrap() / 2.0).round() as i32;
        if !(0..768).contains(&x) || !(0..576).contains(&y) {
            continue;
        }
        checked += 1;
        let got = bgr(&still, x, y + band);
        assert!(
            colours
                .iter()
                .any(|c| c.iter().zip(got).all(|(w, g)| (w - g).abs() < 1.0)),
            "box of {}: {got:?}, want one of {colours:?}",
            b["object_id"]
        );
    }
    assert!(
        checked >= 1,
        "a box of the pair lies inside the frame: {boxes:?}"
    );

    // The camera's frame from above, under the overview: each logged foot point's
    // ground position shows what the first frame shows at that pixel.
    let camera_name = query_json(&store, "SELECT camera FROM runs")[0]["camera"]
        .as_str()
        .unwrap()
        .to_owned();
    let overview = json(a, &format!("/api/overview?site={site}&max_tracks=0"));
    assert_eq!(
        overview["cameras"],
        serde_json::json!([camera_name]),
        "{overview}"
    );
    let feet = log_rows(
        &store,
        "SELECT t.foot_u_px AS u, t.foot_v_px AS v, w.x_m AS x, w.y_m AS y FROM track_points t \
         JOIN world_points w ON w.object_id = t.object_id AND w.t_s = t.t_s ORDER BY t.track_point_id LIMIT 400",
    );
    assert!(feet.len() >= 50, "{} foot points", feet.len());
    let coord = |r: &Value, k: &str| r[k].as_f64().unwrap();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for r in &feet {
        (x0, y0) = (x0.min(coord(r, "x")), y0.min(coord(r, "y")));
        (x1, y1) = (x1.max(coord(r, "x")), y1.max(coord(r, "y")));
    }
    let (x0, y0, x1, y1) = (
        x0.floor() - 2.0,
        y0.floor() - 2.0,
        x1.ceil() + 2.0,
        y1.ceil() + 2.0,
    );
    let (status, head, top) = get(
        a,
        &format!("/api/backdrop?site={site}&camera={camera_name}&x0={x0}&y0={y0}&x1={x1}&y1={y1}"),
        &[],
    );
    assert_eq!(status, 200, "{head}\n{}", String::from_utf8_lossy(&top));
    let top = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&top),
        opencv::imgcodecs::IMREAD_UNCHANGED,
    )
    .unwrap();
    assert_eq!(
        top.channels(),
        4,
        "BGRA: transparent where the camera sees no ground"
    );
    let px_per_m = f64::from(top.cols()) / (x1 - x0);
    assert!((f64::from(top.rows()) / (y1 - y0) - px_per_m).abs() < 0.05 * px_per_m);
    let first = {
        use opencv::prelude::VideoCaptureTrait;
        let mut cap = opencv::videoio::VideoCapture::from_file(
            video.to_str().unwrap(),
            opencv::videoio::CAP_FFMPEG,
        )
        .unwrap();
        let mut m = opencv::core::Mat::default();
        assert!(cap.read(&mut m).unwrap());
        m
    };
    let mut close = 0;
    for r in &feet {
        let (j, i) = (
            ((coord(r, "x") - x0) * px_per_m) as i32,
            ((y1 - coord(r, "y")) * px_per_m) as i32,
        );
        let v = top.at_2d::<opencv::core::Vec4b>(i, j).unwrap();
        assert_eq!(
            v[3], 255,
            "a logged foot point is on the ground the camera sees"
        );
        let want = bgr(
            &first,
            coord(r, "u").round() as i32,
            coord(r, "v").round() as i32,
        );
        if (0..3).all(|k| (f64::from(v[k]) - want[k]).abs() < 40.0) {
            close += 1;
        }
    }
    assert!(
        close * 10 >= feet.len() * 8,
        "{close} of {} foot points show the frame's colour from above",
        feet.len()
    );
    let (status, error) = refused(
        a,
        &format!("/api/backdrop?site={site}&camera=nope&x0=0&y0=0&x1=1&y1=1"),
    );
    assert_eq!(status, 404, "{error}");
    assert!(
        error.contains(&camera_name),
        "the known cameras are listed: {error}"
    );
    let (status, error) = refused(
        a,
        &format!("/api/backdrop?site={site}&camera={camera_name}&x0=0&y0=0&x1=1e9&y1=1"),
    );
    assert_eq!(status, 400, "{error}");
    assert!(error.contains("x0"), "{error}");
    drop(server);

    // The recording moved: no still offered, and asking names the way out.
    std::fs::rename(&video, moved.join("cam1.avi")).unwrap();
    let server = start(&store, &[]);
    let e = json(server.addr, &list);
    assert!(e["rows"][0]["still_t_s"].is_null(), "{e}");
    let (status, error) = refused(server.addr, &target);
    assert_eq!(status, 404, "{error}");
    assert!(error.contains("--videos"), "{error}");
    drop(server);
    // Found by name in --videos; a different file of that name is not the run's.
    std::fs::write(other.join("cam1.avi"), b"not the recording").unwrap();
    let server = start(&store, &["--videos", other.to_str().unwrap()]);
    let (status, error) = refused(server.addr, &target);
    assert_eq!(status, 404, "{error}");
    assert!(error.contains("not the run's video"), "{error}");
    drop(server);
    let server = start(&store, &["--videos", moved.to_str().unwrap()]);
    let (status, _, again) = get(server.addr, &target, &[]);
    assert_eq!(status, 200);
    assert_eq!(again, png, "the same still from the moved recording");
    // Bad requests name their parameter.
    for (target, want, names) in [
        (format!("/api/still?run_key=nope&t_s={t_s}"), 404, "run_key"),
        (format!("/api/still?run_key={run_key}&t_s=NaN"), 400, "t_s"),
        (format!("/api/still?run_key={run_key}"), 400, "t_s"),
        (
            format!("/api/still?run_key={run_key}&t_s=1&a=x"),
            400,
            "\"a\"",
        ),
    ] {
        let (status, error) = refused(server.addr, &target);
        assert_eq!(status, want, "{target}: {error}");
        assert!(error.contains(names), "{target}: {error}");
    }
    let out = crosswatch(
        &store,
        &[
            "serve",
            "--videos",
            dir.path().join("absent").to_str().unwrap(),
        ],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--videos"));
}
