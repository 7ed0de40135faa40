//! TEMPORARY: compare with py-motmetrics output.
#[test]
#[ignore]
fn crosscheck() {
    let dir = std::env::var("XC_DIR").expect("XC_DIR");
    for seed in 0..30 {
        let gt = crosswatch_eval::read_mot(format!("{dir}/gt_{seed}.txt")).expect("gt");
        let pred = crosswatch_eval::read_mot(format!("{dir}/pred_{seed}.txt")).expect("pred");
        let m = crosswatch_eval::evaluate(&gt, &pred, 0.5);
        println!("XC {seed} {}", m.to_json());
    }
}
