//! A formula change is a re-derivation: both versions stay queryable and the log
//! is not touched.

use crosswatch_schema::{FormulaParams, RoadUserClass::*};

use crate::*;

#[test]
fn changing_theta_s_rederives_and_keeps_both_versions() {
    let (_d, mut store) = store_with(&[
        line("car", Vehicle, (-30.0, 0.0), (10.0, 0.0), 0.0, 2.9, 10.0),
        line("ped", Pedestrian, (0.0, -4.5), (0.0, 1.5), 0.0, 2.9, 10.0),
    ]);
    let v1 = derive(&mut store, &FormulaParams::default());
    assert_eq!(v1.formula_version, 1);
    let mut p2 = FormulaParams::default();
    p2.set("risk.theta_s", "0.7").unwrap();
    let v2 = derive(&mut store, &p2);
    assert_eq!(v2.formula_version, 2);
    assert!(v2.new_formula_set && !v2.up_to_date);
    assert_eq!(store.count_rows("runs").unwrap(), 1, "no re-import");
    assert_eq!(store.count_rows("trajectory_points").unwrap(), 60);

    let b = query(
        &store,
        "SELECT a.object_id, a.t_s, a.phi AS phi_1, b.phi AS phi_2, a.speed_kmh \
         FROM risk_all a JOIN risk_all b ON a.object_id = b.object_id AND a.t_s = b.t_s \
         WHERE a.formula_version = 1 AND b.formula_version = 2",
    );
    let (p1, p2s, s) = (f64s(&b, "phi_1"), f64s(&b, "phi_2"), f64s(&b, "speed_kmh"));
    assert_eq!(p1.len(), 58);
    for k in 0..p1.len() {
        let diff = p2s[k].unwrap() - p1[k].unwrap();
        assert!(close(diff, 0.2 * s[k].unwrap(), 1e-9), "Φ₂ − Φ₁ = 0.2·s");
        assert!(diff > 1.0);
    }
    // The unsuffixed view shows the newest version; an older one can be chosen.
    let newest = query(&store, "SELECT DISTINCT formula_version FROM risk");
    assert_eq!(i64s(&newest, "formula_version"), vec![2]);
    let old = rt().block_on(async {
        let s = crosswatch_query::open(&store, Some(1)).await.unwrap();
        crosswatch_query::run_sql(&s.ctx, "SELECT DISTINCT formula_version FROM risk")
            .await
            .unwrap()
    });
    assert_eq!(i64s(&old, "formula_version"), vec![1]);
    // Deriving a version again from the same log does nothing.
    let again = derive(&mut store, &FormulaParams::default());
    assert!(again.up_to_date && again.formula_version == 1);
    // Two versions of one day's partition, each with every formula view, and the
    // day's track index.
    let partitions = crosswatch_store::derived_partitions(store.dir()).unwrap();
    let files: usize = partitions.iter().map(|p| p.files.len()).sum();
    let formula_views =
        crosswatch_query::views::view_names(crosswatch_query::views::ViewKind::Formula);
    assert_eq!((partitions.len(), files), (3, 2 * formula_views.len() + 1));
}
