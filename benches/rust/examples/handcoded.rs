//! The W2 quadrotor tube written by hand with the same interval ops in the same order as the
//! tape (what a perfect compiler of the tape would produce), timed beside `reach`, bits compared.
use reachbox_bench::quadrotor;
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec};
use reachbox_core::{Bounds, DisturbanceMode, Embedding, Interval};

#[inline(always)]
fn field(s: &[f64; 12], u: &[Interval; 2], w: &[Interval; 2], d: &mut [f64; 12]) {
    let x = |j: usize| Interval::hull_of(s[j], s[6 + j]);
    let (sn, cs) = x(4).sin_cos();
    let vy = u[0].mul(sn).neg().add(w[0]);
    let vz = u[0].mul(cs).sub(Interval::point(9.81)).add(w[1]);
    let o = [x(1), vy, x(3), vz, x(5), u[1]];
    for j in 0..6 {
        d[j] = o[j].lo;
        d[6 + j] = o[j].hi;
    }
}

fn tube(lo: &[f64], hi: &[f64], us: &[f64], steps: usize, h: f64, out: &mut Vec<f64>, emb: Option<(&Embedding, &mut reachbox_core::embed::Workspace)>) {
    let mut emb = emb;
    let mut field = |s: &[f64; 12], u: &[Interval; 2], w: &[Interval; 2], d: &mut [f64; 12]| {
        if let Some((e, ws)) = emb.as_mut() {
            let (dl, dh) = d.split_at_mut(6);
            e.eval(&s[..6], &s[6..], u, 0.0, ws, dl, dh);
        } else {
            field(s, u, w, d)
        }
    };
    let w = [Interval { lo: -0.5, hi: 0.5 }; 2];
    let mut s = [0.0; 12];
    s[..6].copy_from_slice(lo);
    s[6..].copy_from_slice(hi);
    out.clear();
    out.extend_from_slice(&s);
    let (mut k1, mut k2, mut k3, mut k4, mut tmp) = ([0.0; 12], [0.0; 12], [0.0; 12], [0.0; 12], [0.0; 12]);
    for k in 0..steps {
        let u = [Interval::point(us[2 * k]), Interval::point(us[2 * k + 1])];
        field(&s, &u, &w, &mut k1);
        for i in 0..12 { tmp[i] = s[i] + 0.5 * h * k1[i]; }
        field(&tmp, &u, &w, &mut k2);
        for i in 0..12 { tmp[i] = s[i] + 0.5 * h * k2[i]; }
        field(&tmp, &u, &w, &mut k3);
        for i in 0..12 { tmp[i] = s[i] + h * k3[i]; }
        field(&tmp, &u, &w, &mut k4);
        let c = h / 6.0;
        for i in 0..12 { s[i] += c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]); }
        out.extend_from_slice(&s);
    }
}

fn main() {
    let reps: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(20000);
    let steps = 100;
    let t = |k: usize| k as f64 * 0.01;
    let tape = quadrotor();
    let b = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]);
    let lo = vec![-0.1, -0.1, -0.1, -0.1, -0.05, -0.05];
    let hi = vec![0.1, 0.1, 0.1, 0.1, 0.05, 0.05];
    let u: Vec<f64> = (0..steps).flat_map(|k| [9.81 + 0.5 * t(k).sin(), 0.3 * (2.0 * t(k)).cos()]).collect();
    let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
    let spec = ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false };
    let inputs = Inputs { lo: &u, hi: &u, rows: steps, m: 2 };
    let r = reach(&emb, &lo, &hi, &inputs, &spec).unwrap();
    let mut out = Vec::new();
    tube(&lo, &hi, &u, steps, 0.01, &mut out, None);
    for k in 0..=steps {
        for j in 0..6 {
            assert_eq!(out[12 * k + j].to_bits(), r.lower[6 * k + j].to_bits(), "lower {k} {j}");
            assert_eq!(out[12 * k + 6 + j].to_bits(), r.upper[6 * k + j].to_bits(), "upper {k} {j}");
        }
    }
    let mode = std::env::args().nth(2).unwrap_or_default();
    for round in 0..5 {
        let (mut a, mut b2) = (0.0, 0.0);
        let t0 = std::time::Instant::now();
        if mode != "hand" {
            for _ in 0..reps { a += reach(&emb, &lo, &hi, &inputs, &spec).unwrap().upper[5]; }
        }
        let t1 = std::time::Instant::now();
        if mode != "engine" && mode != "mixed" {
            for _ in 0..reps { tube(&lo, &hi, &u, steps, 0.01, &mut out, None); b2 += out[11]; }
        }
        let t3 = std::time::Instant::now();
        if mode != "engine" && mode != "hand" {
            let mut ws = emb.workspace();
            for _ in 0..reps { tube(&lo, &hi, &u, steps, 0.01, &mut out, Some((&emb, &mut ws))); b2 += out[11]; }
        }
        let t4 = std::time::Instant::now();
        let per = |d: std::time::Duration| d.as_secs_f64() * 1e6 / reps as f64;
        println!("round {round}: engine {:.2} us, hand {:.2} us, hand RK4 + engine field {:.2} us ({a} {b2})", per(t1 - t0), per(t3 - t1), per(t4 - t3));
    }
}
