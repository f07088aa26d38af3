//! Per-call cost of a tube with 0 steps (the fixed overhead of a call), for instruction counts.
use reachbox_bench::quadrotor;
use reachbox_core::bounds::Bounds;
use reachbox_core::embed::{DisturbanceMode, Embedding};
use reachbox_core::integrate::{reach_lanes, Inputs, Method, Problem, ReachSpec, TubeOut, Record, Watch};
use reachbox_core::Interval;

fn main() {
    let count: usize = std::env::args().nth(1).and_then(|c| c.parse().ok()).unwrap_or(1000);
    let tape = quadrotor();
    let b = Bounds::constant(&[Interval { lo: -0.1, hi: 0.1 }, Interval { lo: -0.1, hi: 0.1 }]);
    let plan = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap().plan();
    let spec = ReachSpec { dt: 0.01, steps: 0, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
    let (lo, hi, u) = ([-0.1; 6], [0.1; 6], [9.81, 0.0]);
    let (mut l, mut h) = (vec![0.0; 6], vec![0.0; 6]);
    let t = std::time::Instant::now();
    for _ in 0..count {
        let emb = Embedding::with_plan(&tape, &b, &[], DisturbanceMode::Face, plan.clone()).unwrap().unwrap();
        let p = Problem { x0_lo: &lo, x0_hi: &hi, inputs: Inputs::constant(&u, &u) };
        let out = TubeOut { lower: &mut l, upper: &mut h, inner_lower: &mut [], inner_upper: &mut [], step_lower: &mut [], step_upper: &mut [] };
        reach_lanes(&emb, &[p], &spec, vec![out], Watch::idle()).pop().unwrap().unwrap();
    }
    println!("{:.3} us per call", t.elapsed().as_secs_f64() * 1e6 / count as f64);
}
