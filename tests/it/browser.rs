//! The dashboard in a real browser: Debian's headless Chromium driven over WebDriver
//! (chromedriver, spoken to directly in JSON over HTTP). The test opens each page,
//! changes the period, class and sort, and checks that the numbers the page shows
//! equal the SQL of `crosswatch query`. It saves a screenshot of each page in
//! `$CARGO_TARGET_DIR/dashboard-screenshots/`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::serve::{pets_store, start};
use crate::webdriver::Driver;
use crate::*;

fn screenshots_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target"));
    let dir = target.join("dashboard-screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn js(driver: &Driver, script: &str) -> Value {
    driver.js(script).unwrap()
}

fn i(v: &Value) -> i64 {
    v.as_i64()
        .or_else(|| v.as_str().and_then(|s| s.parse().ok()))
        .unwrap_or_else(|| panic!("an integer: {v}"))
}

#[test]
fn the_dashboard_in_headless_chromium_shows_the_numbers_of_the_sql() {
    let dir = tempfile::tempdir().unwrap();
    let (store, site) = pets_store(dir.path());
    let server = start(
        &store,
        &["--site", site.to_str().unwrap(), "--allow-derive"],
    );
    let driver = Driver::start().unwrap();
    let shots = screenshots_dir();
    let base = format!("http://{}/", server.addr);
    let sql_i = |q: &str| -> i64 { i(&query_json(&store, q)[0]["n"]) };

    // Overview: the grid of every class, then pedestrians only.
    driver.goto(&format!("{base}#overview")).unwrap();
    driver.settle().unwrap();
    let cells = || {
        js(
            &driver,
            "const d = document.getElementById('overview-summary').dataset; return [Number(d.cells), Number(d.userDays)]",
        )
    };
    let want = |class: &str| -> Value {
        let r = &query_json(
            &store,
            &format!(
                "SELECT count(*) AS cells, sum(users) AS users FROM \
                 (SELECT cell_x, cell_y, sum(users) AS users FROM occupancy_grid WHERE {class} GROUP BY cell_x, cell_y)"
            ),
        )[0];
        json!([r["cells"], r["users"]])
    };
    assert_eq!(cells(), want("TRUE"));
    let tracks = js(
        &driver,
        "return document.querySelectorAll('#map polyline.track').length",
    );
    assert_eq!(i(&tracks), 19, "every PETS walker drawn");
    let zones = js(
        &driver,
        "return document.querySelectorAll('#map polygon.zone').length",
    );
    assert!(i(&zones) >= 4, "the site's zones drawn: {zones}");
    driver.screenshot(&shots.join("overview.png")).unwrap();
    driver.set("class", "pedestrian").unwrap();
    assert_eq!(cells(), want("class = 'pedestrian'"));
    driver.set("class", "").unwrap();

    // Counts: per-class totals, then a period with nothing in it.
    driver.goto(&format!("{base}#counts")).unwrap();
    driver.settle().unwrap();
    let shown = js(
        &driver,
        "return [...document.querySelectorAll('#counts-totals tbody tr')].map(r => \
           [r.children[0].textContent, Number(r.children[1].textContent.replace(/,/g, ''))])",
    );
    let want: Vec<Value> = query_json(
        &store,
        "SELECT class, sum(users) AS users FROM counts GROUP BY class ORDER BY class",
    )
    .iter()
    .map(|r| json!([r["class"], r["users"]]))
    .collect();
    assert_eq!(shown, Value::Array(want));
    let tmc_rows = js(
        &driver,
        "return document.querySelectorAll('#tmc-table tbody tr').length",
    );
    let want_tmc = sql_i("SELECT count(*) AS n FROM (SELECT DISTINCT approach, class FROM tmc)");
    assert_eq!(i(&tmc_rows), want_tmc);
    driver.screenshot(&shots.join("counts.png")).unwrap();
    driver.set("to", "2009-04-01").unwrap();
    driver.set("from", "2009-04-01").unwrap();
    let empty = js(
        &driver,
        "return document.querySelectorAll('#counts-totals tbody tr').length",
    );
    assert_eq!(i(&empty), 0, "no counts on a day without data");
    driver.set("from", "2009-03-31").unwrap();
    driver.set("to", "2009-03-31").unwrap();

    // Safety: the pyramid, the encounters' total, a sort by TTC.
    driver.goto(&format!("{base}#safety")).unwrap();
    driver.settle().unwrap();
    let levels = js(
        &driver,
        "return JSON.parse(document.getElementById('pyramid').dataset.levels)",
    );
    // Every level the page shows has the SQL's count (0 where none), and every
    // level the SQL finds is shown.
    let want = query_json(
        &store,
        "SELECT level, count(*) AS n FROM encounters GROUP BY level",
    );
    let shown = levels.as_object().expect("levels by name");
    assert_eq!(shown.len(), 4, "the four pyramid levels: {levels}");
    for (level, n) in shown {
        let expected = want
            .iter()
            .find(|r| r["level"] == level.as_str())
            .map_or(0, |r| r["n"].as_i64().unwrap());
        assert_eq!(i(n), expected, "pyramid {level}: {levels}");
    }
    assert!(
        want.iter()
            .all(|r| shown.contains_key(r["level"].as_str().unwrap())),
        "{want:?} {levels}"
    );
    let total = js(
        &driver,
        "return document.getElementById('encounters-count').dataset.total",
    );
    assert_eq!(i(&total), sql_i("SELECT count(*) AS n FROM encounters"));
    js(
        &driver,
        "document.querySelector('#encounters th[data-key=min_distance_m]').click()",
    );
    driver.settle().unwrap();
    let first = js(
        &driver,
        "return document.querySelector('#encounters tbody td[data-key=min_distance_m]').textContent",
    );
    let closest = query_json(&store, "SELECT min(min_distance_m) AS d FROM encounters")[0]["d"]
        .as_f64()
        .unwrap();
    assert_eq!(first.as_str().unwrap(), format!("{closest:.2}"));
    driver.screenshot(&shots.join("safety.png")).unwrap();
    driver.set("class", "cyclist").unwrap();
    let total = js(
        &driver,
        "return document.getElementById('encounters-count').dataset.total",
    );
    assert_eq!(
        i(&total),
        sql_i(
            "SELECT count(*) AS n FROM encounters WHERE class_a = 'cyclist' OR class_b = 'cyclist'"
        )
    );
    driver.set("class", "").unwrap();

    // Formula versions: encounters per level in v1 and v2.
    driver.goto(&format!("{base}#versions")).unwrap();
    driver.settle().unwrap();
    let rows = js(
        &driver,
        "return [...document.querySelectorAll('#compare-encounter-levels tbody tr')].map(r => \
           [r.children[0].textContent, Number(r.children[1].textContent.replace(/,/g, '')), Number(r.children[2].textContent.replace(/,/g, ''))])",
    );
    let rows = rows.as_array().unwrap().clone();
    assert!(!rows.is_empty());
    for r in &rows {
        let level = r[0].as_str().unwrap();
        for (k, v) in [(1, 1usize), (2, 2)] {
            let n = sql_i(&format!(
                "SELECT count(*) AS n FROM encounters_all WHERE formula_version = {v} AND level = '{level}'"
            ));
            assert_eq!(i(&r[k]), n, "{level} v{v}");
        }
    }
    driver.screenshot(&shots.join("versions.png")).unwrap();

    // Deriving from the page (--allow-derive): a third version, then compared with v1.
    js(
        &driver,
        "document.getElementById('derive-set').value = 'risk.theta_s=0.7'; \
         document.getElementById('derive-run').click()",
    );
    driver.settle().unwrap();
    let derived = js(
        &driver,
        "return [document.getElementById('derive-result').dataset.version, document.getElementById('compare-to').value]",
    );
    assert_eq!(
        derived,
        serde_json::json!(["3", "3"]),
        "the page derived v3 and compares it"
    );
    assert_eq!(
        sql_i("SELECT count(*) AS n FROM formula_sets"),
        3,
        "one formula set appended"
    );
    let rows = js(
        &driver,
        "return [...document.querySelectorAll('#compare-encounter-levels tbody tr')].map(r => \
           [r.children[0].textContent, Number(r.children[2].textContent.replace(/,/g, ''))])",
    );
    for r in rows.as_array().unwrap() {
        let level = r[0].as_str().unwrap();
        let n = sql_i(&format!(
            "SELECT count(*) AS n FROM encounters_all WHERE formula_version = 3 AND level = '{level}'"
        ));
        assert_eq!(i(&r[1]), n, "{level} v3");
    }
    driver.screenshot(&shots.join("derive.png")).unwrap();

    // Data: every run listed.
    driver.goto(&format!("{base}#data")).unwrap();
    driver.settle().unwrap();
    let runs = js(
        &driver,
        "return document.querySelectorAll('#runs tbody tr').length",
    );
    assert_eq!(i(&runs), sql_i("SELECT count(*) AS n FROM runs"));
    js(&driver, "document.getElementById('check').click()");
    let t0 = Instant::now();
    while js(
        &driver,
        "return document.getElementById('health').dataset.ok || ''",
    ) == ""
    {
        assert!(t0.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        js(
            &driver,
            "return document.getElementById('health').dataset.ok"
        ),
        "true"
    );
    driver.screenshot(&shots.join("data.png")).unwrap();
}
