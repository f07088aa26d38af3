//! Criterion benches of the engine: decompositions, one embedding evaluation, RK4 rollouts, the
//! floor (two point rollouts of the same tape), batches (lock-step lanes against one problem at a
//! time, one thread), scaling with the number of states, grid queries.
//! Run: `cargo bench -p reachbox-bench` (see BENCHMARKS.md).

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use reachbox_bench::{bicycle, quadrotor, traffic};
use reachbox_core::bounds::{Bounds, Component, Coord, GridTable};
use reachbox_core::decomp::{d_cos, d_mul, d_sin};
use reachbox_core::integrate::{reach, reach_lanes, simulate, Inputs, Method, Problem, ReachSpec, TubeData, LANES, Record, Watch};
use reachbox_core::{DisturbanceMode, Embedding, Interval};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64
}

fn decompositions(c: &mut Criterion) {
    let mut s = 1u64;
    let pts: Vec<(f64, f64)> = (0..1024).map(|_| (lcg(&mut s) * 20.0 - 10.0, lcg(&mut s) * 20.0 - 10.0)).collect();
    let mut g = c.benchmark_group("decomposition (per call)");
    g.throughput(criterion::Throughput::Elements(1024));
    g.bench_function("d_sin", |b| b.iter(|| pts.iter().map(|&(x, y)| d_sin(black_box(x), y)).sum::<f64>()));
    g.bench_function("d_cos", |b| b.iter(|| pts.iter().map(|&(x, y)| d_cos(black_box(x), y)).sum::<f64>()));
    g.bench_function("d_mul", |b| {
        b.iter(|| {
            pts.iter()
                .map(|&(x, y)| d_mul([black_box(x.min(y)), -1.0], [x.max(y), 2.0]).unwrap())
                .sum::<f64>()
        })
    });
    g.finish();
}

fn spec(steps: usize, inflate: bool) -> ReachSpec {
    ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate, record: Record::All }
}

fn embedding_and_rollouts(c: &mut Criterion) {
    let quad = quadrotor();
    let qb = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]);
    let qe = Embedding::new(&quad, &qb, &[], DisturbanceMode::Face).unwrap();
    let bike = bicycle();
    let bb = Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]);
    let be = Embedding::new(&bike, &bb, &[], DisturbanceMode::Face).unwrap();
    let qlo = [-0.1, -0.1, -0.1, -0.1, -0.05, -0.05];
    let qhi = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05];
    let blo = [-0.5, -0.5, -0.05, 20.0];
    let bhi = [0.5, 0.5, 0.05, 20.0];
    let uq = [9.81, 0.0];
    let ub = [-2.0, 0.1];

    let mut g = c.benchmark_group("embedding evaluation");
    for (name, emb, lo, hi, u) in [
        ("quadrotor", &qe, &qlo[..], &qhi[..], &uq[..]),
        ("bicycle", &be, &blo[..], &bhi[..], &ub[..]),
    ] {
        let ui: Vec<Interval> = u.iter().map(|&v| Interval::point(v)).collect();
        let mut ws = emb.workspace();
        let n = lo.len();
        let (mut dl, mut dh) = (vec![0.0; n], vec![0.0; n]);
        g.bench_function(name, |b| b.iter(|| emb.eval(black_box(lo), hi, &ui, 0.0, &mut ws, &mut dl, &mut dh)));
    }
    g.finish();

    let mut g = c.benchmark_group("RK4 100 steps");
    for (name, emb, lo, hi, u) in [
        ("quadrotor", &qe, &qlo[..], &qhi[..], &uq[..]),
        ("bicycle", &be, &blo[..], &bhi[..], &ub[..]),
    ] {
        for inflate in [false, true] {
            let id = format!("{name} tube{}", if inflate { " (inflate)" } else { "" });
            g.bench_function(id, |b| b.iter(|| reach(emb, black_box(lo), hi, &Inputs::constant(u, u), &spec(100, inflate)).unwrap()));
        }
        let tape = emb.tape();
        let wmid = vec![0.0; tape.p()];
        g.bench_function(format!("{name} two point rollouts"), |b| {
            b.iter(|| {
                let a = simulate(tape, &[], black_box(lo), u, 1, &wmid, 1, 0.01, 100, 1, 0.0).unwrap();
                let c = simulate(tape, &[], black_box(hi), u, 1, &wmid, 1, 0.01, 100, 1, 0.0).unwrap();
                (a, c)
            })
        });
    }
    g.finish();
}

fn batches(c: &mut Criterion) {
    // 256 quadrotor tubes from a partition of one box, 100 RK4 steps, on one thread
    let quad = quadrotor();
    let qb = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]);
    let emb = Embedding::new(&quad, &qb, &[], DisturbanceMode::Face).unwrap();
    let boxes: Vec<(Vec<f64>, Vec<f64>)> = (0..256)
        .map(|i| {
            let lo: Vec<f64> = (0..6).map(|j| -0.1 + 0.05 * ((i >> j) & 3) as f64 * if j < 4 { 1.0 } else { 0.5 }).collect();
            let hi: Vec<f64> = lo.iter().enumerate().map(|(j, v)| v + if j < 4 { 0.05 } else { 0.025 }).collect();
            (lo, hi)
        })
        .collect();
    let u = [9.81, 0.0];
    let inputs = Inputs::constant(&u, &u);
    let problems: Vec<Problem> = boxes.iter().map(|(lo, hi)| Problem { x0_lo: lo, x0_hi: hi, inputs }).collect();
    let sp = spec(100, false);
    let mut g = c.benchmark_group("256 quadrotor tubes, RK4 100 steps, one thread");
    g.sample_size(20);
    g.bench_function("one problem at a time", |b| {
        b.iter(|| problems.iter().map(|p| reach(&emb, p.x0_lo, p.x0_hi, &p.inputs, &sp).unwrap().upper[600]).sum::<f64>())
    });
    g.bench_function(format!("lock-step lanes of {LANES}"), |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for chunk in problems.chunks(LANES) {
                let mut tubes: Vec<TubeData> = chunk.iter().map(|_| TubeData::zeros(6, &sp)).collect();
                let outs = tubes.iter_mut().map(|t| t.as_out()).collect();
                reach_lanes(&emb, chunk, &sp, outs, Watch::idle()).into_iter().for_each(|r| r.unwrap());
                acc += tubes[0].upper[600];
            }
            acc
        })
    });
    g.finish();
}

fn scaling(c: &mut Criterion) {
    let mut g = c.benchmark_group("traffic chain, RK4 1000 steps");
    g.sample_size(20);
    for n in [10usize, 30, 100, 300] {
        let tape = traffic(n);
        let b = Bounds::constant(&[Interval { lo: 20.0, hi: 30.0 }]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let lo: Vec<f64> = (0..n).map(|i| 50.0 + (i % 7) as f64).collect();
        let hi: Vec<f64> = lo.iter().map(|v| v + 5.0).collect();
        for inflate in [false, true] {
            let id = BenchmarkId::new(if inflate { "inflate" } else { "plain" }, n);
            g.bench_with_input(id, &n, |bch, _| {
                bch.iter(|| reach(&emb, black_box(&lo), &hi, &Inputs::constant(&[], &[]), &spec(1000, inflate)).unwrap())
            });
        }
    }
    g.finish();
}

fn grid_queries(c: &mut Criterion) {
    let ax: Vec<f64> = (0..2048).map(|i| -10.0 + 20.0 * i as f64 / 2047.0).collect();
    let lo: Vec<f64> = ax.iter().map(|v| v.sin() - 0.1).collect();
    let hi: Vec<f64> = ax.iter().map(|v| v.sin() + 0.1).collect();
    let t1 = GridTable::new(vec![Coord::X(0)], vec![ax], &lo, &hi, Interval::ENTIRE).unwrap();
    let b1 = Bounds::new(vec![Component::Table(t1.into())]);
    let a2: Vec<f64> = (0..128).map(|i| i as f64 / 127.0).collect();
    let v2: Vec<f64> = (0..128 * 128).map(|i| ((i * 37) % 101) as f64).collect();
    let t2 = GridTable::new(vec![Coord::X(0), Coord::X(1)], vec![a2.clone(), a2], &v2, &v2, Interval::ENTIRE).unwrap();
    let b2 = Bounds::new(vec![Component::Table(t2.into())]);
    let mut s = 9u64;
    let boxes: Vec<[Interval; 2]> = (0..1024)
        .map(|_| {
            let (a, w) = (lcg(&mut s) * 0.9, lcg(&mut s) * 0.1);
            let (c0, w2) = (lcg(&mut s) * 0.9, lcg(&mut s) * 0.1);
            [Interval { lo: a, hi: a + w }, Interval { lo: c0, hi: c0 + w2 }]
        })
        .collect();
    let mut g = c.benchmark_group("grid query (per query)");
    g.throughput(criterion::Throughput::Elements(1024));
    g.bench_function("1-D, 2048 nodes", |bch| {
        bch.iter(|| boxes.iter().map(|q| b1.eval(0, black_box(q), &[]).lo).sum::<f64>())
    });
    g.bench_function("2-D, 128 x 128 nodes", |bch| {
        bch.iter(|| boxes.iter().map(|q| b2.eval(0, black_box(q), &[]).lo).sum::<f64>())
    });
    g.finish();
}

/// Jacobians of the quadrotor (6 states, 2 inputs, 2 disturbances) and the bicycle: point,
/// interval (over a box), mixed (eq. 7.17, natural order, midpoint centre); one embedding
/// evaluation of the same box beside them for scale.
fn jacobians(c: &mut Criterion) {
    use reachbox_core::deriv::jacobian::{self, Scratch};
    let mut g = c.benchmark_group("jacobian (per call)");
    let qz = [0.1, -0.1, 0.2, 0.0, 0.05, -0.05, 9.81, 0.0, 0.0, 0.0];
    let bz = [0.0, 0.0, 0.02, 20.0, -2.0, 0.1, 0.0];
    for (name, tape, z, hw) in [("quadrotor", quadrotor(), &qz[..], 0.1), ("bicycle", bicycle(), &bz[..], 0.05)] {
        let vars = z.len();
        let boxz: Vec<Interval> = z.iter().map(|&v| Interval { lo: v - hw, hi: v + hw }).collect();
        let mut sp = Scratch::new(&tape);
        let mut si = Scratch::new(&tape);
        let mut out = vec![0.0; tape.n() * vars];
        let mut iout = vec![Interval::point(0.0); tape.n() * vars];
        g.bench_function(BenchmarkId::new("point", name), |b| {
            b.iter(|| jacobian::point(&tape, black_box(z), 0.0, &[], &mut sp, &mut out, None))
        });
        g.bench_function(BenchmarkId::new("interval", name), |b| {
            b.iter(|| jacobian::bounds(&tape, black_box(&boxz), 0.0, &[], &mut si, &mut iout))
        });
        g.bench_function(BenchmarkId::new("mixed", name), |b| {
            b.iter(|| jacobian::mixed(&tape, black_box(&boxz), z, None, 0.0, &[], &mut si, &mut iout, None).unwrap())
        });
    }
    g.finish();
}

/// The mixed-Jacobian tube of the body-frame quadrotor (eq. 6.17, 5 states) with a feedback gain
/// (u1 = g - 2 v, u2 = -2 th: the LQR gain's tube grows without bound over 10 s in these
/// coordinates), 1000 Euler steps of 0.01 (the JAX peer's `mjacemb` measured 9.2 ms for this on the same kind
/// of machine), beside the natural tube of the same problem.
fn mixed_tubes(c: &mut Criterion) {
    use reachbox_bench::body_frame_quadrotor;
    use reachbox_core::embed::mixed::MixedEmbedding;
    use reachbox_core::integrate::mixed::{reach_mixed, Reference};
    let tape = body_frame_quadrotor();
    let bounds = Bounds::constant(&[Interval { lo: -0.05, hi: 0.05 }]);
    // u = u_r + K (x - x_r)
    let k = [0.0, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, -2.0];
    let emb = MixedEmbedding::new(&tape, &bounds, &[], DisturbanceMode::Face, Some(&k), None).unwrap();
    let nat = Embedding::new(&tape, &bounds, &[], DisturbanceMode::Face).unwrap();
    let lo = [-0.01, -0.01, -0.01, -0.01, -0.01];
    let hi = [0.01, 0.01, 0.01, 0.01, 0.01];
    let xr0 = [0.0; 5];
    let u = [9.81, 0.0];
    let inputs = Inputs::constant(&u, &u);
    let spec = ReachSpec { dt: 0.01, steps: 1000, substeps: 0, method: Method::Euler, t0: 0.0, inflate: false, record: Record::All };
    let mut g = c.benchmark_group("mixed-jacobian tube, body-frame quadrotor, 1000 Euler steps");
    g.sample_size(20);
    g.bench_function("mixed-jacobian", |b| {
        b.iter(|| reach_mixed(&emb, None, black_box(&lo), &hi, Reference::From(&xr0), &inputs, &spec, None, Watch::idle(), None).unwrap())
    });
    g.bench_function("natural (same problem, open loop)", |b| {
        b.iter(|| reach(&nat, black_box(&lo), &hi, &inputs, &spec).unwrap())
    });
    g.finish();
}

criterion_group!(benches, decompositions, embedding_and_rollouts, batches, scaling, grid_queries, jacobians, mixed_tubes);
criterion_main!(benches);
