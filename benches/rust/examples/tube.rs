//! One 100-step RK4 tube of the quadrotor or the bicycle (W2 / W1 in Rust), in a loop: for
//! profiles and instruction counts.
//! `cargo run --release -p reachbox-bench --example tube [quad|bike] [reps]`
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec, Record};
use reachbox_core::{DisturbanceMode, Embedding};

fn main() {
    let model = std::env::args().nth(1).unwrap_or_else(|| "quad".into());
    let reps: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(20000);
    let steps = 100;
    // the inputs of W1 / W2: held over each step, changing between steps
    let reachbox_bench::Workload { tape, bounds: b, lo, hi, u } = reachbox_bench::workload(&model, steps);
    let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
    let spec = ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
    let inputs = Inputs { lo: &u, hi: &u, rows: steps, m: 2 };
    let start = std::time::Instant::now();
    let mut acc = 0.0;
    for _ in 0..reps {
        acc += reach(&emb, &lo, &hi, &inputs, &spec).unwrap().upper[tape.n() - 1];
    }
    println!("{model}: {:.2} us per {steps}-step tube ({acc})", start.elapsed().as_secs_f64() * 1e6 / reps as f64);
}
