//! Validated tubes against the `inflate = true` RK4 tube (issue 17), side by side in one run:
//! 100 steps of 0.01 on the quadrotor and the bicycle, rounds alternating, medians of rounds.
//! `cargo run --release -p reachbox-bench --example validated [quad|bike|both] [rounds] [reps of one kind [rk4]]`
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec, Record};
use reachbox_core::{DisturbanceMode, Embedding};
use std::time::Instant;

fn main() {
    let which = std::env::args().nth(1).unwrap_or_else(|| "both".into());
    let rounds: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(15);
    let only: usize = std::env::args().nth(3).map(|s| s.parse().unwrap()).unwrap_or(0);
    let steps = 100;
    for model in ["quad", "bike"] {
        if which != "both" && which != model {
            continue;
        }
        let reachbox_bench::Workload { tape, bounds: b, lo, hi, u } = reachbox_bench::workload(model, steps);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let inputs = Inputs { lo: &u, hi: &u, rows: steps, m: 2 };
        let rk = ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
        let va = ReachSpec { method: Method::Validated, inflate: false, ..rk };
        if only > 0 {
            // (for instruction counts: `... validated quad 1 1000 [rk4]` runs one kind only)
            let spec = if std::env::args().nth(4).as_deref() == Some("rk4") { rk } else { va };
            for _ in 0..only {
                std::hint::black_box(reach(&emb, &lo, &hi, &inputs, &spec).unwrap());
            }
            return;
        }
        let time = |spec: &ReachSpec, reps: usize| {
            let start = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(reach(&emb, &lo, &hi, &inputs, spec).unwrap());
            }
            start.elapsed().as_secs_f64() * 1e6 / reps as f64
        };
        let (mut a, mut v) = (Vec::new(), Vec::new());
        for _ in 0..rounds {
            a.push(time(&rk, 400));
            v.push(time(&va, 100));
        }
        let med = |x: &mut Vec<f64>| {
            x.sort_by(|p, q| p.partial_cmp(q).unwrap());
            x[x.len() / 2]
        };
        let (ma, mv) = (med(&mut a), med(&mut v));
        let (ta, tv) = (reach(&emb, &lo, &hi, &inputs, &rk).unwrap(), reach(&emb, &lo, &hi, &inputs, &va).unwrap());
        let n = tape.n();
        let width = |t: &reachbox_core::integrate::TubeData, j: usize| t.upper[steps * n + j] - t.lower[steps * n + j];
        let worst = (0..n).map(|j| width(&tv, j) / width(&ta, j).max(1e-300)).fold(0.0, f64::max);
        println!("{model}: inflate RK4 {ma:.1} us, validated {mv:.1} us per {steps}-step tube: {:.2}x; widest final-width ratio {worst:.5}", mv / ma);
    }
}
