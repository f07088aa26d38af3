//! `sensitivity MODE COUNT`: COUNT icy-road bicycle tubes (28 RK4 steps of 0.1, 4 moves of 7) with
//! (`sens`) or without (`tube`) their sensitivities, for instruction counts side by side;
//! `sensitivity ratio ROUNDS`: wall-clock medians of both, alternated in one run, and their ratio.
//! `sens` / `ratio` carry the 56 input directions and the 8 initial ends; `sens-inputs` /
//! `ratio-inputs` the 56 input directions only.
use reachbox_bench::bicycle;
use reachbox_core::bounds::Bounds;
use reachbox_core::deriv::sensitivity::{reach_sensitivity, SensitivityProblem, Wrt};
use reachbox_core::embed::Embedding;
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec, Record, Watch};
use reachbox_core::{DisturbanceMode, Interval};

fn main() {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "sens".into());
    let count: usize = std::env::args().nth(2).and_then(|c| c.parse().ok()).unwrap_or(1);
    let tape = bicycle();
    let bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.8 }]);
    let mv = [[-1.0, 0.05], [0.5, -0.1], [-2.0, 0.08], [1.0, 0.02]];
    let u: Vec<f64> = (0..28).flat_map(|k| mv[k / 7]).collect();
    let (lo, hi) = ([-0.2, -0.3, -0.05, 9.75], [0.2, 0.3, 0.05, 10.25]);
    let spec = ReachSpec { dt: 0.1, steps: 28, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
    let emb = Embedding::new(&tape, &bounds, &[], DisturbanceMode::Face).unwrap();
    let mut acc = 0.0;
    let wrt = if mode.ends_with("-inputs") { Wrt::INPUTS } else { Wrt::ALL };
    let what = if wrt == Wrt::ALL { "56 inputs + 8 initial ends" } else { "56 inputs" };
    if mode.starts_with("ratio") {
        let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &lo, x0_hi: &hi, u: &u, rows: 28, hold: 1, wrt };
        let inputs = Inputs { lo: &u, hi: &u, rows: 28, m: 2 };
        let time = |f: &mut dyn FnMut(), reps: usize| {
            let t = std::time::Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64
        };
        let (mut a, mut b) = (vec![], vec![]);
        for _ in 0..count.max(5) {
            a.push(time(&mut || acc += reach(&emb, &lo, &hi, &inputs, &spec).unwrap().upper[100], 200));
            b.push(time(&mut || acc += reach_sensitivity(&p, &spec, Watch::idle()).unwrap().d[7], 20));
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (ta, tb) = (med(&mut a), med(&mut b));
        println!("one tube {:.1} us, with sensitivities ({what}) {:.1} us: {:.1}x ({acc:.1})", ta * 1e6, tb * 1e6, tb / ta);
        return;
    }
    for _ in 0..count {
        if mode.starts_with("sens") {
            let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &lo, x0_hi: &hi, u: &u, rows: 28, hold: 1, wrt };
            let s = reach_sensitivity(&p, &spec, Watch::idle()).unwrap();
            acc += s.d[s.d.len() - 1] + s.tube.upper[100];
        } else {
            let t = reach(&emb, &lo, &hi, &Inputs { lo: &u, hi: &u, rows: 28, m: 2 }, &spec).unwrap();
            acc += t.upper[100];
        }
    }
    println!("{acc}");
}
