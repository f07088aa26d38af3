//! `mixed_tube COUNT`: COUNT mixed-Jacobian tubes of the body-frame quadrotor (1000 Euler steps),
//! for instruction counts (see benches/engine.rs `mixed_tubes`).
use reachbox_bench::body_frame_quadrotor;
use reachbox_core::bounds::Bounds;
use reachbox_core::embed::mixed::MixedEmbedding;
use reachbox_core::integrate::mixed::{reach_mixed, Reference};
use reachbox_core::integrate::{Inputs, Method, ReachSpec, Record, Watch};
use reachbox_core::{DisturbanceMode, Interval};

fn main() {
    let count: usize = std::env::args().nth(1).and_then(|c| c.parse().ok()).unwrap_or(1);
    let tape = body_frame_quadrotor();
    let bounds = Bounds::constant(&[Interval { lo: -0.05, hi: 0.05 }]);
    let k = [0.0, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, -2.0];
    let emb = MixedEmbedding::new(&tape, &bounds, &[], DisturbanceMode::Face, Some(&k), None).unwrap();
    let (lo, hi, xr0, u) = ([-0.01; 5], [0.01; 5], [0.0; 5], [9.81, 0.0]);
    let spec = ReachSpec { dt: 0.01, steps: 1000, substeps: 0, method: Method::Euler, t0: 0.0, inflate: false, record: Record::All };
    let mut w = 0.0;
    for _ in 0..count {
        let t = reach_mixed(&emb, None, &lo, &hi, Reference::From(&xr0), &Inputs::constant(&u, &u), &spec, None, Watch::idle(), None).unwrap();
        w += t.tube.upper[5000] - t.tube.lower[5000];
    }
    println!("{w}");
}
