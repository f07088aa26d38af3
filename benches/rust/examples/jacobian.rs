//! `jacobian MODEL KIND COUNT`: COUNT Jacobians of the quadrotor or the bicycle (KIND point,
//! interval or mixed), for instruction counts (benches/icount.sh).
use reachbox_bench::{bicycle, quadrotor};
use reachbox_core::deriv::jacobian::{self, Scratch};
use reachbox_core::Interval;
use std::hint::black_box;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (tape, z, hw) = match args.get(1).map(String::as_str) {
        Some("bike") => (bicycle(), vec![0.0, 0.0, 0.02, 20.0, -2.0, 0.1, 0.0], 0.05),
        _ => (quadrotor(), vec![0.1, -0.1, 0.2, 0.0, 0.05, -0.05, 9.81, 0.0, 0.0, 0.0], 0.1),
    };
    let count: usize = args.get(3).and_then(|c| c.parse().ok()).unwrap_or(1000);
    let boxz: Vec<Interval> = z.iter().map(|&v| Interval { lo: v - hw, hi: v + hw }).collect();
    let mut sp = Scratch::new(&tape);
    let mut si = Scratch::new(&tape);
    let mut out = vec![0.0; tape.n() * z.len()];
    let mut iout = vec![Interval::point(0.0); tape.n() * z.len()];
    for _ in 0..count {
        match args.get(2).map(String::as_str) {
            Some("point") => jacobian::point(&tape, black_box(&z), 0.0, &[], &mut sp, &mut out, None),
            Some("interval") => jacobian::bounds(&tape, black_box(&boxz), 0.0, &[], &mut si, &mut iout),
            _ => jacobian::mixed(&tape, black_box(&boxz), &z, None, 0.0, &[], &mut si, &mut iout, None).unwrap(),
        }
    }
    black_box((&out, &iout));
}
