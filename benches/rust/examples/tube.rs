//! One 100-step RK4 tube of the quadrotor or the bicycle (W2 / W1 in Rust), in a loop: for
//! profiles and instruction counts.
//! `cargo run --release -p reachbox-bench --example tube [quad|bike] [reps]`
use reachbox_bench::{bicycle, quadrotor};
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec, Record};
use reachbox_core::{Bounds, DisturbanceMode, Embedding, Interval};

fn main() {
    let model = std::env::args().nth(1).unwrap_or_else(|| "quad".into());
    let reps: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(20000);
    let steps = 100;
    // the inputs of W1 / W2: held over each step, changing between steps
    let t = |k: usize| k as f64 * 0.01;
    let (tape, b, lo, hi, u): (_, _, Vec<f64>, Vec<f64>, Vec<f64>) = match model.as_str() {
        "quad" => (
            quadrotor(),
            Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]),
            vec![-0.1, -0.1, -0.1, -0.1, -0.05, -0.05],
            vec![0.1, 0.1, 0.1, 0.1, 0.05, 0.05],
            (0..steps).flat_map(|k| [9.81 + 0.5 * t(k).sin(), 0.3 * (2.0 * t(k)).cos()]).collect(),
        ),
        "bike" => (
            bicycle(),
            Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]),
            vec![-0.5, -0.5, -0.05, 20.0],
            vec![0.5, 0.5, 0.05, 20.0],
            (0..steps).flat_map(|k| [-2.0 - 10.0 * t(k), 0.3 * (3.0 * t(k)).sin()]).collect(),
        ),
        other => panic!("unknown model {other}: quad or bike"),
    };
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
