//! The W2 quadrotor tube written by hand with the same interval ops in the same order as the
//! tape (what a perfect compiler of the tape would give: no dispatch, no copies, the state in
//! registers), timed beside `reach`; the tubes are compared bit for bit first.
//! `cargo run --release -p reachbox-bench --example handcoded [reps] [engine|hand|mixed]`
//! (`mixed`: this file's RK4 loop around the engine's embedding evaluation.)
use reachbox_bench::quadrotor;
use reachbox_core::embed::Workspace;
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec, Record};
use reachbox_core::{Bounds, DisturbanceMode, Embedding, Interval};

const WIND: [Interval; 2] = [Interval { lo: -0.5, hi: 0.5 }; 2];

/// The embedding of eq. 3.19 with interval wind: no output reads its own state, so it is the
/// natural inclusion over the box.
#[inline(always)]
fn field(s: &[f64; 12], u: &[Interval; 2], d: &mut [f64; 12]) {
    let x = |j: usize| Interval::hull_of(s[j], s[6 + j]);
    let (sn, cs) = x(4).sin_cos();
    let vy = u[0].mul(sn).neg().add(WIND[0]);
    let vz = u[0].mul(cs).sub(Interval::point(9.81)).add(WIND[1]);
    let o = [x(1), vy, x(3), vz, x(5), u[1]];
    for j in 0..6 {
        d[j] = o[j].lo;
        d[6 + j] = o[j].hi;
    }
}

/// Classic RK4 on the embedding, the engine's expressions; every box into `out`.
fn tube(mut f: impl FnMut(&[f64; 12], &[Interval; 2], &mut [f64; 12]), lo: &[f64], hi: &[f64], us: &[f64], h: f64, out: &mut Vec<f64>) {
    let mut s = [0.0; 12];
    s[..6].copy_from_slice(lo);
    s[6..].copy_from_slice(hi);
    out.clear();
    out.extend_from_slice(&s);
    let (mut k1, mut k2, mut k3, mut k4, mut tmp) = ([0.0; 12], [0.0; 12], [0.0; 12], [0.0; 12], [0.0; 12]);
    for uk in us.chunks_exact(2) {
        let u = [Interval::point(uk[0]), Interval::point(uk[1])];
        let stage = |tmp: &mut [f64; 12], c: f64, k: &[f64; 12]| {
            for i in 0..12 {
                tmp[i] = s[i] + c * k[i];
            }
        };
        f(&s, &u, &mut k1);
        stage(&mut tmp, 0.5 * h, &k1);
        f(&tmp, &u, &mut k2);
        stage(&mut tmp, 0.5 * h, &k2);
        f(&tmp, &u, &mut k3);
        stage(&mut tmp, h, &k3);
        f(&tmp, &u, &mut k4);
        let c = h / 6.0;
        for i in 0..12 {
            s[i] += c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out.extend_from_slice(&s);
    }
}

fn main() {
    let reps: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(20000);
    let mode = std::env::args().nth(2).unwrap_or_default();
    let steps = 100;
    let t = |k: usize| k as f64 * 0.01;
    let tape = quadrotor();
    let b = Bounds::constant(&WIND);
    let lo = vec![-0.1, -0.1, -0.1, -0.1, -0.05, -0.05];
    let hi = vec![0.1, 0.1, 0.1, 0.1, 0.05, 0.05];
    let u: Vec<f64> = (0..steps).flat_map(|k| [9.81 + 0.5 * t(k).sin(), 0.3 * (2.0 * t(k)).cos()]).collect();
    let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
    let spec = ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
    let inputs = Inputs { lo: &u, hi: &u, rows: steps, m: 2 };
    let engine_field = |ws: &mut Workspace, s: &[f64; 12], u: &[Interval; 2], d: &mut [f64; 12]| {
        let (dl, dh) = d.split_at_mut(6);
        emb.eval(&s[..6], &s[6..], u, 0.0, ws, dl, dh);
    };
    // the same bits from the engine, the hand-written tube and the engine's field in this loop
    let r = reach(&emb, &lo, &hi, &inputs, &spec).unwrap();
    let (mut hand, mut mixed) = (Vec::new(), Vec::new());
    tube(field, &lo, &hi, &u, 0.01, &mut hand);
    let mut ws = emb.workspace();
    tube(|s, u, d| engine_field(&mut ws, s, u, d), &lo, &hi, &u, 0.01, &mut mixed);
    for k in 0..=steps {
        for j in 0..6 {
            let want = (r.lower[6 * k + j].to_bits(), r.upper[6 * k + j].to_bits());
            for (name, t) in [("hand", &hand), ("mixed", &mixed)] {
                assert_eq!((t[12 * k + j].to_bits(), t[12 * k + 6 + j].to_bits()), want, "{name}: step {k}, state {j}");
            }
        }
    }
    for round in 0..5 {
        let per = |d: std::time::Duration| d.as_secs_f64() * 1e6 / reps as f64;
        let mut acc = 0.0;
        let t0 = std::time::Instant::now();
        if mode.is_empty() || mode == "engine" {
            for _ in 0..reps {
                acc += reach(&emb, &lo, &hi, &inputs, &spec).unwrap().upper[5];
            }
        }
        let t1 = std::time::Instant::now();
        if mode.is_empty() || mode == "hand" {
            for _ in 0..reps {
                tube(field, &lo, &hi, &u, 0.01, &mut hand);
                acc += hand[11];
            }
        }
        let t2 = std::time::Instant::now();
        if mode.is_empty() || mode == "mixed" {
            for _ in 0..reps {
                tube(|s, u, d| engine_field(&mut ws, s, u, d), &lo, &hi, &u, 0.01, &mut mixed);
                acc += mixed[11];
            }
        }
        let t3 = std::time::Instant::now();
        println!(
            "round {round}: engine {:.2} us, hand {:.2} us, hand RK4 + engine field {:.2} us per 100-step tube ({acc})",
            per(t1 - t0),
            per(t2 - t1),
            per(t3 - t2)
        );
    }
}
