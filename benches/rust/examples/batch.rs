//! W3 in Rust: 4096 quadrotor tubes (a partition of one box), 100 RK4 steps, per problem
//! (`reach` in a rayon loop) vs lock-step lanes (`reach_batch`), alternating.
//! `cargo run --release -p reachbox-bench --example batch [reps] [threads]`
use rayon::prelude::*;
use reachbox_bench::quadrotor;
use reachbox_core::integrate::{reach, reach_batch, BatchItem, Inputs, Method, Problem, ReachSpec, Record};
use reachbox_core::{Bounds, DisturbanceMode, Embedding, Interval};
use std::time::Instant;

fn main() {
    let reps: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(5);
    let threads: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(0);
    rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().unwrap();
    let tape = quadrotor();
    let b = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]);
    let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
    let spec = ReachSpec { dt: 0.01, steps: 100, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
    // 4 x 4 x 4 x 4 x 4 x 4 partition of [-0.1, 0.1]^4 x [-0.05, 0.05]^2
    let (lo0, hi0) = ([-0.1, -0.1, -0.1, -0.1, -0.05, -0.05], [0.1, 0.1, 0.1, 0.1, 0.05, 0.05]);
    let boxes: Vec<([f64; 6], [f64; 6])> = (0..4096)
        .map(|i| {
            let (mut lo, mut hi) = ([0.0; 6], [0.0; 6]);
            for j in 0..6 {
                let c = (i >> (2 * j)) & 3;
                let w = (hi0[j] - lo0[j]) / 4.0;
                lo[j] = lo0[j] + c as f64 * w;
                hi[j] = lo[j] + w;
            }
            (lo, hi)
        })
        .collect();
    let u = Inputs::constant(&[9.81, 0.0], &[9.81, 0.0]);
    let items: Vec<BatchItem> = boxes
        .iter()
        .map(|(lo, hi)| BatchItem { embedding: 0, problem: Problem { x0_lo: lo, x0_hi: hi, inputs: u } })
        .collect();
    let embs = [emb];
    let (mut per, mut lanes) = (vec![], vec![]);
    for _ in 0..reps {
        if std::env::var_os("LANES_ONLY").is_some() {
            let t = Instant::now();
            reach_batch(&embs, &items, &spec);
            lanes.push(t.elapsed().as_secs_f64() * 1e3);
            per.push(f64::NAN);
            continue;
        }
        let t = Instant::now();
        let a: Vec<_> = items.par_iter().map(|it| reach(&embs[0], it.problem.x0_lo, it.problem.x0_hi, &u, &spec).unwrap()).collect();
        per.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let bt = reach_batch(&embs, &items, &spec);
        lanes.push(t.elapsed().as_secs_f64() * 1e3);
        assert!(a.iter().zip(&bt).all(|(x, y)| Some(x) == y.as_ref().ok()), "lanes differ from single tubes");
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (p, l) = (med(&mut per), med(&mut lanes));
    println!("4096 tubes, 100 steps: per problem {p:.1} ms, lanes {l:.1} ms ({:.2}x)", p / l);
}
