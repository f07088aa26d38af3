//! Hand-built tapes of the benchmark models (the same expressions the Python tracer produces).

use reachbox_core::tape::Op::{self, *};
use reachbox_core::{Bounds, Interval, Tape};

/// A 100-step tube workload: tape, bounds, initial box and held inputs (`steps` rows of m = 2).
pub struct Workload {
    pub tape: Tape,
    pub bounds: Bounds,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub u: Vec<f64>,
}

/// W2 (`"quad"`: the quadrotor in an interval wind) or W1 (`"bike"`: the bicycle with an interval
/// disturbance), inputs changing every step of 0.01.
pub fn workload(model: &str, steps: usize) -> Workload {
    let t = |k: usize| k as f64 * 0.01;
    match model {
        "quad" => Workload {
            tape: quadrotor(),
            bounds: Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }, Interval { lo: -0.5, hi: 0.5 }]),
            lo: vec![-0.1, -0.1, -0.1, -0.1, -0.05, -0.05],
            hi: vec![0.1, 0.1, 0.1, 0.1, 0.05, 0.05],
            u: (0..steps).flat_map(|k| [9.81 + 0.5 * t(k).sin(), 0.3 * (2.0 * t(k)).cos()]).collect(),
        },
        "bike" => Workload {
            tape: bicycle(),
            bounds: Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]),
            lo: vec![-0.5, -0.5, -0.05, 20.0],
            hi: vec![0.5, 0.5, 0.05, 20.0],
            u: (0..steps).flat_map(|k| [-2.0 - 10.0 * t(k), 0.3 * (3.0 * t(k)).sin()]).collect(),
        },
        other => panic!("unknown model {other}: quad or bike"),
    }
}

/// Planar quadrotor, eq. 3.19: x = [y, vy, z, vz, th, om], u = [u1, u2], w = [w1, w2].
pub fn quadrotor() -> Tape {
    let ops = vec![
        X(0), X(1), X(2), X(3), X(4), X(5), U(0), U(1), W(0), W(1), // 0..9
        Sin(4), Mul(6, 10), Neg(11), Add(12, 8), // 10..13: vy' = -u1 sin th + w1
        Cos(4), Mul(6, 14), Const(9.81), Sub(15, 16), Add(17, 9), // 14..18: vz' = u1 cos th - g + w2
    ];
    Tape::new(ops, vec![1, 13, 3, 18, 5, 7], 6, 2, 2, 0).unwrap()
}

/// Body-frame planar quadrotor, eq. 6.17: x = [y, h, z, v, th], u = [u1, u2], w = [g] (wind).
pub fn body_frame_quadrotor() -> Tape {
    let ops = vec![
        X(0), X(1), X(2), X(3), X(4), U(0), U(1), W(0), // 0..7
        Cos(4), Sin(4), Const(9.81), // 8..10
        Mul(1, 8), Mul(3, 9), Sub(11, 12), // 11..13 y' = h cos th - v sin th
        Mul(10, 9), Neg(14), Mul(7, 8), Add(15, 16), // 14..17 h' = -g sin th + w cos th
        Mul(1, 9), Mul(3, 8), Add(18, 19), // 18..20 z' = h sin th + v cos th
        Mul(10, 8), Sub(5, 21), Mul(7, 9), Sub(22, 23), // 21..24 v' = u1 - g cos th - w sin th
    ];
    Tape::new(ops, vec![13, 17, 20, 24, 6], 5, 2, 1, 0).unwrap()
}

/// Kinematic bicycle, eq. 3.9 with v' = u1 + w (ch. 2.6.1): x = [X, Y, psi, v], u = [a, delta].
pub fn bicycle() -> Tape {
    let (lr, lf) = (3.3, 2.2);
    let ops = vec![
        X(0), X(1), X(2), X(3), U(0), U(1), W(0), // 0..6
        Tan(5), Const(lr / (lf + lr)), Mul(8, 7), Atan(9), // 7..10 beta
        Add(2, 10), Cos(11), Mul(3, 12), // 11..13 X'
        Sin(11), Mul(3, 14), // 14..15 Y'
        Const(1.0 / lr), Mul(3, 16), Sin(10), Mul(17, 18), // 16..19 psi'
        Add(4, 6), // 20 v'
    ];
    Tape::new(ops, vec![13, 15, 19, 20], 4, 2, 1, 0).unwrap()
}

/// A chain of n traffic cells (cell transmission model, as the TIRA toolbox's link example):
/// flow into cell i is min(c, v x_{i-1}, w (xbar - x_i)), the inflow into cell 0 is the
/// disturbance w0 and the outflow of the last cell min(c, v x_{n-1}); x_i' = in_i - out_i.
pub fn traffic(n: usize) -> Tape {
    let (c, v, w, xbar) = (40.0, 0.5, 0.25, 320.0);
    let mut ops: Vec<Op> = (0..n as u32).map(X).collect();
    let push = |ops: &mut Vec<Op>, op: Op| -> u32 {
        ops.push(op);
        (ops.len() - 1) as u32
    };
    let kc = push(&mut ops, Const(c));
    let kv = push(&mut ops, Const(v));
    let kw = push(&mut ops, Const(w));
    let kx = push(&mut ops, Const(xbar));
    let inflow = push(&mut ops, W(0));
    let mut flows = vec![inflow];
    for i in 1..n as u32 {
        let send = push(&mut ops, Mul(kv, i - 1));
        let room = push(&mut ops, Sub(kx, i));
        let recv = push(&mut ops, Mul(kw, room));
        let m1 = push(&mut ops, Min(send, recv));
        let f = push(&mut ops, Min(m1, kc));
        flows.push(f);
    }
    let send = push(&mut ops, Mul(kv, n as u32 - 1));
    let last = push(&mut ops, Min(send, kc));
    flows.push(last);
    let mut outs = Vec::with_capacity(n);
    for i in 0..n {
        outs.push(push(&mut ops, Sub(flows[i], flows[i + 1])));
    }
    Tape::new(ops, outs, n, 0, 1, 0).unwrap()
}
