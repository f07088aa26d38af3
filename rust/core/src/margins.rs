//! Box-obstacle separation margins of a tube, for tube MPC (`reachbox.mpc.Avoid`, thesis eq. 3.8).
//!
//! The boxes checked are every sample box of the tube and the hull of every two consecutive ones
//! (`2 rows - 1` boxes, samples first). A box `[L, H]` is separated from an obstacle `[O_lo, O_hi]`
//! over the coordinates `dims` when one of its `2d` face separations is positive: `O_lo,f -
//! H_dims[f]` (the obstacle above the box in that coordinate), then `L_dims[f] - O_hi,f` (below).
//! The margin is their maximum (exact), or the log-sum-exp lower bound of it with temperature tau,
//! `top + tau ln sum exp((a - top) / tau) - tau ln(2d)`, whose derivative along the inputs is the
//! softmax-weighted sum of the faces' derivatives. A hull's end takes the derivative of the box
//! end it is (the earlier box at a tie).

/// The tube's box ends: `lo`, `hi` of `rows x n`; with derivatives `dlo`, `dhi` of `rows x n x nz`.
pub struct Ends<'a> {
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    pub d: Option<(&'a [f64], &'a [f64])>,
    pub rows: usize,
    pub n: usize,
    pub nz: usize,
}

impl Ends<'_> {
    /// The ends of box `b` (sample `b` for `b < rows`, else the hull of samples `b - rows` and
    /// `b - rows + 1`) into `l`, `h` (n), and for each end the sample row it is (whose derivative
    /// it takes: the earlier at a tie).
    fn box_ends(&self, b: usize, l: &mut [f64], h: &mut [f64], l_row: &mut [usize], h_row: &mut [usize]) {
        let n = self.n;
        for i in 0..n {
            if b < self.rows {
                (l[i], h[i], l_row[i], h_row[i]) = (self.lo[b * n + i], self.hi[b * n + i], b, b);
            } else {
                let c = b - self.rows;
                let (l0, l1, h0, h1) = (self.lo[c * n + i], self.lo[(c + 1) * n + i], self.hi[c * n + i], self.hi[(c + 1) * n + i]);
                (l[i], l_row[i]) = if l0 <= l1 { (l0, c) } else { (l1, c + 1) };
                (h[i], h_row[i]) = if h0 >= h1 { (h0, c) } else { (h1, c + 1) };
            }
        }
    }

    fn derivative(&self, upper: bool, row: usize, i: usize) -> &[f64] {
        let (dlo, dhi) = self.d.expect("derivatives");
        let at = (row * self.n + i) * self.nz;
        &(if upper { dhi } else { dlo })[at..at + self.nz]
    }
}

/// One constraint of a [`Program`] (the built-in constraints of `reachbox.mpc`).
pub enum Part {
    /// Obstacles `olo`, `ohi` (`k x d`) over the coordinates `dims`: the margins of [`separations`].
    Avoid { olo: Vec<f64>, ohi: Vec<f64>, dims: Vec<usize> },
    /// Boxes inside `[lo, hi]` on its finite sides: `lo_dims` with the lower ends `lo`, `hi_dims`
    /// with the upper ends `hi`; the final box only, or (`every`) every sample box and step hull.
    /// Margins `L_i - lo_i` box-major, then `hi_i - H_i` box-major (linear: smooth = exact).
    Inside { every: bool, lo_dims: Vec<usize>, lo: Vec<f64>, hi_dims: Vec<usize>, hi: Vec<f64> },
}

impl Part {
    /// Its number of margins for a tube of `rows` samples.
    pub fn len(&self, rows: usize) -> usize {
        let boxes = if rows == 0 { 0 } else { 2 * rows - 1 };
        match self {
            Part::Avoid { olo, dims, .. } => boxes * if dims.is_empty() { 0 } else { olo.len() / dims.len() },
            Part::Inside { every, lo_dims, hi_dims, .. } => (if *every { boxes } else { rows.min(1) }) * (lo_dims.len() + hi_dims.len()),
        }
    }
}

/// A cost over the box centres `C = (L + H) / 2` at every `stride`-th sample (the move
/// boundaries), summed in the order of `reachbox.mpc.costs`' numpy formulas (the same bits).
pub enum Cost {
    /// `GoalDistance`: `sum_rows sqrt(|C_dims - center|^2 + eps2)`.
    Goal { dims: Vec<usize>, center: Vec<f64>, eps2: f64 },
    /// `CenterSum`: `weight sum_rows C_dim`.
    Center { dim: usize, weight: f64 },
}

/// The margins of several constraints of one tube in one pass, concatenated in order, and
/// optionally a cost (what `TubeMPC` hands its solver at every point: one call instead of one per
/// constraint and cost).
pub struct Program {
    pub parts: Vec<Part>,
    pub cost: Option<Cost>,
    pub stride: usize,
}

/// numpy's sum of a contiguous float64 array (pairwise: 8 accumulators, blocks of 128), so that
/// the costs give the bits of the Python formulas.
fn numpy_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        return a.iter().fold(0.0, |s, &v| s + v);
    }
    if n > 128 {
        let half = n / 2 - (n / 2) % 8;
        return numpy_sum(&a[..half]) + numpy_sum(&a[half..]);
    }
    let mut r = [0.0; 8];
    r.copy_from_slice(&a[..8]);
    let mut i = 8;
    while i < n - n % 8 {
        for j in 0..8 {
            r[j] += a[i + j];
        }
        i += 8;
    }
    let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for &v in &a[i..] {
        res += v;
    }
    res
}

impl Program {
    /// The cost of the tube `t` (0 without one) and, with its derivatives, its gradient into `dj` (nz).
    pub fn cost(&self, t: &Ends, dj: &mut [f64]) -> f64 {
        let Some(cost) = self.cost.as_ref().filter(|_| t.rows > 0) else { return 0.0 };
        let (n, nz) = (t.n, t.nz);
        let rows: Vec<usize> = (0..t.rows).step_by(self.stride.max(1)).collect();
        let centre = |r: usize, i: usize| 0.5 * (t.lo[r * n + i] + t.hi[r * n + i]);
        let dcentre = |r: usize, i: usize, z: usize| {
            let (dlo, dhi) = t.d.expect("derivatives");
            0.5 * (dlo[(r * n + i) * nz + z] + dhi[(r * n + i) * nz + z])
        };
        match cost {
            Cost::Goal { dims, center, eps2 } => {
                let k = dims.len();
                let mut e = vec![0.0; rows.len() * k];
                let mut dist = Vec::with_capacity(rows.len());
                for (q, &r) in rows.iter().enumerate() {
                    for (f, (&i, &c)) in dims.iter().zip(center).enumerate() {
                        e[q * k + f] = centre(r, i) - c;
                    }
                    let sq: Vec<f64> = e[q * k..(q + 1) * k].iter().map(|v| v * v).collect();
                    dist.push((numpy_sum(&sq) + eps2).sqrt());
                }
                if t.d.is_some() {
                    // (the gradient's terms in numpy's einsum order for these layouts: the
                    // coordinates outside, the rows inside)
                    dj.fill(0.0);
                    for (f, &i) in dims.iter().enumerate() {
                        for (q, &r) in rows.iter().enumerate() {
                            let w = e[q * k + f] / dist[q];
                            for (z, o) in dj.iter_mut().enumerate() {
                                *o += w * dcentre(r, i, z);
                            }
                        }
                    }
                }
                numpy_sum(&dist)
            }
            Cost::Center { dim, weight } => {
                // (the Python formula: weight * (0.5 * the rows' sum of L + U))
                let c: Vec<f64> = rows.iter().map(|&r| t.lo[r * n + dim] + t.hi[r * n + dim]).collect();
                if let Some((dlo, dhi)) = t.d {
                    // (the Python formula: weight * 0.5 * the rows' sum of dL + dU)
                    for (z, o) in dj.iter_mut().enumerate() {
                        let at = |r: usize| (r * n + dim) * nz + z;
                        let sum = rows[1..].iter().fold(dlo[at(rows[0])] + dhi[at(rows[0])], |s, &r| s + (dlo[at(r)] + dhi[at(r)]));
                        *o = weight * 0.5 * sum;
                    }
                }
                weight * (0.5 * numpy_sum(&c))
            }
        }
    }

    /// The number of margins of a tube of `rows` samples.
    pub fn len(&self, rows: usize) -> usize {
        self.parts.iter().map(|p| p.len(rows)).sum()
    }

    /// Every part's margins into `g` (`len(rows)`) and, with the ends' derivatives, their rows
    /// into `jac` (`len(rows) x nz`); the obstacles' need `tau` (their smooth margins).
    pub fn eval(&self, t: &Ends, tau: Option<f64>, g: &mut [f64], jac: &mut [f64]) {
        let (n, nz) = (t.n, t.nz);
        let with_jac = t.d.is_some();
        assert!(g.len() == self.len(t.rows) && jac.len() == if with_jac { g.len() * nz } else { 0 }, "program: outputs");
        assert!(!with_jac || tau.is_some(), "program: derivatives of the smooth margins only");
        let boxes = if t.rows == 0 { 0 } else { 2 * t.rows - 1 };
        let (mut l, mut h) = (vec![0.0; n], vec![0.0; n]);
        let (mut l_row, mut h_row) = (vec![0usize; n], vec![0usize; n]);
        let mut at = 0;
        for part in &self.parts {
            let len = part.len(t.rows);
            let (gp, jp) = (&mut g[at..at + len], if with_jac { &mut jac[at * nz..(at + len) * nz] } else { &mut [][..] });
            match part {
                Part::Avoid { olo, ohi, dims } => separations(olo, ohi, dims, t, tau, gp, jp),
                Part::Inside { every, lo_dims, lo, hi_dims, hi } => {
                    let which = if *every { 0..boxes } else { t.rows.saturating_sub(1)..t.rows };
                    let (nl, nb) = (lo_dims.len(), which.len());
                    for (q, b) in which.enumerate() {
                        t.box_ends(b, &mut l, &mut h, &mut l_row, &mut h_row);
                        for (f, (&i, &v)) in lo_dims.iter().zip(lo).enumerate() {
                            let o = q * nl + f;
                            gp[o] = l[i] - v;
                            if with_jac {
                                jp[o * nz..(o + 1) * nz].copy_from_slice(t.derivative(false, l_row[i], i));
                            }
                        }
                        for (f, (&i, &v)) in hi_dims.iter().zip(hi).enumerate() {
                            let o = nb * nl + q * hi_dims.len() + f;
                            gp[o] = v - h[i];
                            if with_jac {
                                for (d, &s) in jp[o * nz..(o + 1) * nz].iter_mut().zip(t.derivative(true, h_row[i], i)) {
                                    *d = -s;
                                }
                            }
                        }
                    }
                }
            }
            at += len;
        }
    }
}

/// Faces whose separation is this many temperatures below the largest are left out of the
/// log-sum-exp (weight below e^-40).
const SKIP: f64 = 40.0;

/// The margins of every box `b` (samples, then hulls) and obstacle `j` (`olo`, `ohi`: `k x d`) at
/// `g[b * k + j]`, and with derivatives their rows `jac[(b * k + j) * nz ..]` (smooth margins
/// only: `tau` given). `g` has `(2 rows - 1) k` entries, `jac` that times `nz`.
pub fn separations(olo: &[f64], ohi: &[f64], dims: &[usize], t: &Ends, tau: Option<f64>, g: &mut [f64], jac: &mut [f64]) {
    let (d, n, nz) = (dims.len(), t.n, t.nz);
    let k = if d == 0 { 0 } else { olo.len() / d };
    let boxes = if t.rows == 0 { 0 } else { 2 * t.rows - 1 };
    assert!(olo.len() == k * d && ohi.len() == k * d && dims.iter().all(|&i| i < n), "separations: obstacles");
    assert!(t.lo.len() == t.rows * n && t.hi.len() == t.rows * n && g.len() == boxes * k, "separations: ends");
    let derivs = t.d.filter(|_| tau.is_some());
    if let Some((dlo, dhi)) = derivs {
        assert!(dlo.len() == t.rows * n * nz && dhi.len() == t.rows * n * nz && jac.len() == boxes * k * nz, "separations: derivatives");
    }
    // per box: its ends and, for each end, the sample row whose derivative it has
    let (mut l, mut h) = (vec![0.0; n], vec![0.0; n]);
    let (mut l_row, mut h_row) = (vec![0usize; n], vec![0usize; n]);
    let (mut a, mut e) = (vec![0.0; 2 * d], vec![0.0; 2 * d]);
    let log_faces = ((2 * d) as f64).ln();
    for b in 0..boxes {
        t.box_ends(b, &mut l, &mut h, &mut l_row, &mut h_row);
        for j in 0..k {
            for f in 0..d {
                a[f] = olo[j * d + f] - h[dims[f]];
                a[d + f] = l[dims[f]] - ohi[j * d + f];
            }
            let top = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let out = b * k + j;
            let Some(tau) = tau else {
                g[out] = top;
                continue;
            };
            // (for the value alone, a face more than 40 tau below the top adds less than e^-40
            // to a sum >= 1, below its rounding: its exp is skipped, as the log of a sum that is
            // exactly 1; the derivative's weights keep every face)
            let skip = if derivs.is_some() { f64::INFINITY } else { SKIP };
            let mut s = 0.0;
            for (ef, &af) in e.iter_mut().zip(&a) {
                let z = (af - top) / tau;
                *ef = if z < -skip { 0.0 } else { z.exp() };
                s += *ef;
            }
            g[out] = top + if s == 1.0 { 0.0 } else { tau * s.ln() } - tau * log_faces;
            if let Some((dlo, dhi)) = derivs {
                let row = &mut jac[out * nz..(out + 1) * nz];
                row.fill(0.0);
                for f in 0..2 * d {
                    let w = e[f] / s;
                    // face f < d reads -dH of coordinate dims[f], face d + f dL of dims[f]
                    let (i, upper) = if f < d { (dims[f], true) } else { (dims[f - d], false) };
                    let (src, r, sign) = if upper { (dhi, h_row[i], -w) } else { (dlo, l_row[i], w) };
                    let dz = &src[(r * n + i) * nz..(r * n + i + 1) * nz];
                    for (o, &v) in row.iter_mut().zip(dz) {
                        *o += sign * v;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::Rng;

    /// A brute-force margin of one box: max over the faces, written from the definition.
    fn face_max(olo: &[f64], ohi: &[f64], dims: &[usize], l: &[f64], h: &[f64]) -> f64 {
        let mut m = f64::NEG_INFINITY;
        for (f, &i) in dims.iter().enumerate() {
            m = m.max(olo[f] - h[i]).max(l[i] - ohi[f]);
        }
        m
    }

    #[test]
    fn exact_margins_are_the_face_maximum_of_samples_and_hulls() {
        let mut r = Rng::new(5);
        let (rows, n, dims) = (6, 3, [2usize, 0]);
        let lo: Vec<f64> = (0..rows * n).map(|_| r.uniform(-2.0, 2.0)).collect();
        let hi: Vec<f64> = lo.iter().map(|&v| v + r.uniform(0.0, 1.0)).collect();
        let (olo, ohi) = (vec![-0.5, 0.0, 1.0, -1.0], vec![0.5, 1.0, 1.5, 0.0]);
        let t = Ends { lo: &lo, hi: &hi, d: None, rows, n, nz: 0 };
        let mut g = vec![0.0; (2 * rows - 1) * 2];
        separations(&olo, &ohi, &dims, &t, None, &mut g, &mut []);
        for b in 0..2 * rows - 1 {
            let (l, h): (Vec<f64>, Vec<f64>) = if b < rows {
                (lo[b * n..(b + 1) * n].to_vec(), hi[b * n..(b + 1) * n].to_vec())
            } else {
                let c = b - rows;
                ((0..n).map(|i| lo[c * n + i].min(lo[(c + 1) * n + i])).collect(), (0..n).map(|i| hi[c * n + i].max(hi[(c + 1) * n + i])).collect())
            };
            for j in 0..2 {
                assert_eq!(g[b * 2 + j], face_max(&olo[j * 2..j * 2 + 2], &ohi[j * 2..j * 2 + 2], &dims, &l, &h));
            }
        }
    }

    #[test]
    fn smooth_margins_bound_the_exact_ones_and_their_derivative_is_the_finite_difference() {
        let mut r = Rng::new(8);
        let (rows, n, nz, dims) = (5, 2, 3, [0usize, 1]);
        let lo: Vec<f64> = (0..rows * n).map(|_| r.uniform(-2.0, 2.0)).collect();
        let hi: Vec<f64> = lo.iter().map(|&v| v + r.uniform(0.1, 1.0)).collect();
        // the ends move linearly along z: lo(z) = lo + dlo z
        let dlo: Vec<f64> = (0..rows * n * nz).map(|_| r.uniform(-1.0, 1.0)).collect();
        let dhi: Vec<f64> = (0..rows * n * nz).map(|_| r.uniform(-1.0, 1.0)).collect();
        let (olo, ohi) = (vec![-0.3, -0.2], vec![0.4, 0.6]);
        let tau = 0.3;
        let boxes = 2 * rows - 1;
        let eval = |z: &[f64]| {
            let at = |v: &[f64], dv: &[f64]| -> Vec<f64> { (0..rows * n).map(|e| v[e] + (0..nz).map(|q| dv[e * nz + q] * z[q]).sum::<f64>()).collect() };
            let (l, h) = (at(&lo, &dlo), at(&hi, &dhi));
            let (mut g, mut ge) = (vec![0.0; boxes], vec![0.0; boxes]);
            separations(&olo, &ohi, &dims, &Ends { lo: &l, hi: &h, d: None, rows, n, nz }, Some(tau), &mut g, &mut []);
            separations(&olo, &ohi, &dims, &Ends { lo: &l, hi: &h, d: None, rows, n, nz }, None, &mut ge, &mut []);
            (g, ge)
        };
        let (g, ge) = eval(&[0.0; 3]);
        assert!(g.iter().zip(&ge).all(|(s, e)| s <= e), "the soft max is a lower bound");
        let mut jac = vec![0.0; boxes * nz];
        let mut g2 = vec![0.0; boxes];
        separations(&olo, &ohi, &dims, &Ends { lo: &lo, hi: &hi, d: Some((&dlo, &dhi)), rows, n, nz }, Some(tau), &mut g2, &mut jac);
        assert_eq!(g, g2);
        for q in 0..nz {
            let step = 1e-6;
            let mut zp = [0.0; 3];
            zp[q] = step;
            let mut zm = [0.0; 3];
            zm[q] = -step;
            let (gp, _) = eval(&zp);
            let (gm, _) = eval(&zm);
            for b in 0..boxes {
                let fd = (gp[b] - gm[b]) / (2.0 * step);
                // (a hull's end switches rows at a tie: away from ties the derivative is smooth)
                assert!((fd - jac[b * nz + q]).abs() <= 1e-6 * (1.0 + fd.abs()), "box {b} dir {q}: {fd} vs {}", jac[b * nz + q]);
            }
        }
    }

    #[test]
    fn a_program_concatenates_its_parts_margins_in_order() {
        let mut r = Rng::new(3);
        let (rows, n, nz) = (5, 3, 2);
        let lo: Vec<f64> = (0..rows * n).map(|_| r.uniform(-2.0, 2.0)).collect();
        let hi: Vec<f64> = lo.iter().map(|&v| v + r.uniform(0.1, 1.0)).collect();
        let dlo: Vec<f64> = (0..rows * n * nz).map(|_| r.uniform(-1.0, 1.0)).collect();
        let dhi: Vec<f64> = (0..rows * n * nz).map(|_| r.uniform(-1.0, 1.0)).collect();
        let t = Ends { lo: &lo, hi: &hi, d: Some((&dlo, &dhi)), rows, n, nz };
        let (olo, ohi, dims) = (vec![-0.5, 0.0, 1.0, -1.0], vec![0.5, 1.0, 1.5, 0.0], vec![2usize, 0]);
        let program = Program {
            parts: vec![
                Part::Inside { every: false, lo_dims: vec![1], lo: vec![-3.0], hi_dims: vec![0, 2], hi: vec![3.0, 2.5] },
                Part::Avoid { olo: olo.clone(), ohi: ohi.clone(), dims: dims.clone() },
                Part::Inside { every: true, lo_dims: vec![0, 2], lo: vec![-4.0, -3.0], hi_dims: vec![1], hi: vec![3.5] },
            ],
            cost: None,
            stride: 1,
        };
        let boxes = 2 * rows - 1;
        assert_eq!(program.len(rows), 3 + 2 * boxes + 3 * boxes);
        let mut g = vec![0.0; program.len(rows)];
        let mut jac = vec![0.0; g.len() * nz];
        program.eval(&t, Some(0.2), &mut g, &mut jac);
        // the final box: lower side of coordinate 1, then upper sides of 0 and 2
        let last = (rows - 1) * n;
        assert_eq!(&g[..3], &[lo[last + 1] + 3.0, 3.0 - hi[last], 2.5 - hi[last + 2]]);
        assert_eq!(&jac[..nz], &dlo[(last + 1) * nz..(last + 2) * nz]);
        assert_eq!(jac[nz], -dhi[last * nz]);
        // the obstacles: what separations gives
        let (mut gs, mut js) = (vec![0.0; 2 * boxes], vec![0.0; 2 * boxes * nz]);
        separations(&olo, &ohi, &dims, &t, Some(0.2), &mut gs, &mut js);
        assert_eq!(&g[3..3 + 2 * boxes], &gs[..]);
        assert_eq!(&jac[3 * nz..(3 + 2 * boxes) * nz], &js[..]);
        // every box (samples, then hulls, ends taking the earlier row's derivative at a tie)
        let at = 3 + 2 * boxes;
        let (mut l, mut h, mut lr, mut hr) = (vec![0.0; n], vec![0.0; n], vec![0; n], vec![0; n]);
        for b in 0..boxes {
            t.box_ends(b, &mut l, &mut h, &mut lr, &mut hr);
            if b >= rows {
                let c = b - rows;
                assert_eq!(l[0], lo[c * n].min(lo[(c + 1) * n]));
                assert_eq!(h[1], hi[c * n + 1].max(hi[(c + 1) * n + 1]));
            }
            assert_eq!(g[at + 2 * b], l[0] + 4.0);
            assert_eq!(g[at + 2 * b + 1], l[2] + 3.0);
            assert_eq!(g[at + 2 * boxes + b], 3.5 - h[1]);
            let row = at + 2 * boxes + b;
            assert_eq!(jac[row * nz], -dhi[(hr[1] * n + 1) * nz]);
        }
        // values alone: the same margins
        let mut g2 = vec![0.0; g.len()];
        program.eval(&Ends { d: None, ..t }, Some(0.2), &mut g2, &mut []);
        assert_eq!(g, g2);
    }

}
