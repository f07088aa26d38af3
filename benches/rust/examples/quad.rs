use reachbox_bench::quadrotor;
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec};
use reachbox_core::{Bounds, DisturbanceMode, Embedding, Interval};
fn main() {
    let tape = quadrotor();
    let b = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]);
    let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
    let lo = [-0.1, -0.1, -0.1, -0.1, -0.05, -0.05];
    let hi = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05];
    let spec = ReachSpec { dt: 0.01, steps: 100, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false };
    let t = std::time::Instant::now();
    let mut acc = 0.0;
    let reps: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(20000);
    for _ in 0..reps { acc += reach(&emb, &lo, &hi, &Inputs::constant(&[9.81, 0.0], &[9.81, 0.0]), &spec).unwrap().upper[5]; }
    println!("{:.2} us per 100-step tube ({acc})", t.elapsed().as_secs_f64() * 1e6 / reps as f64);
}
