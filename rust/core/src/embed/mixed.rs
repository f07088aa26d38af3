//! The Jacobian-based embedding of thesis ch. 7.4 around a reference trajectory: eq. 7.27, with a
//! feedback gain eq. 7.29 (eq. 7.30 with state-dependent bounds; eq. 7.41 when the model is
//! written with the disturbance's mean substituted, see `System.reach`).
//!
//! With `X = [lo, hi]` (hulled with the reference `x_r`), the input interval `u` of the step (its
//! midpoint `u_r`), the closed-loop inputs `U = u + K (X - x_r)` and the disturbance bounds `W`
//! over the box (with `w_r` the midpoint of the bounds at `x_r`), the mixed Jacobian
//! `[Mx Mu Mw]` over `(X, U, W)` around `c = (x_r, u_r, w_r)` gives, for every `z` of the box,
//! `f(z) - f(c) in Mx (x - x_r) + Mu (u - u_r) + Mw (w - w_r)` (eq. 7.26). With `u - u_r =
//! (u_ol - u_r) + K (x - x_r)` the field on a face `F` of the box is
//!
//! `f(c) + (Mx + Mu K)(F - x_r) + Mu (u - u_r) + Mw (W_F - w_r)`
//!
//! whose lower end on the lower face of coordinate i is the lower component i of the embedding
//! (upper likewise). `W_F` is bounded over the face (`DisturbanceMode::Face`, Theorem 5) or over
//! the whole box (`Box`, Theorem 1). Since eq. 7.26 holds for any centre in the box, the tube is an
//! over-approximation whatever `x_r` is; the reference only has to be near the middle of the set
//! for the tube to be tight (by default the nominal trajectory `x_r' = f(x_r, u_r, w_r)`, see
//! [`MixedEmbedding::reference_velocity`]).
//!
//! Sign convention (eq. 7.28): the true system must be driven by `u = u_r + K (x - x_r)`, with the
//! same `x_r(t)` the tube was computed with.

use super::DisturbanceMode;
use crate::bounds::Bounds;
use crate::deriv::jacobian::{self, Scratch};
use crate::interval::Interval;
use crate::tape::Tape;

/// The Jacobian-based embedding of one tape with its bounds, disturbance mode, feedback gain `K`
/// (`u = u_r + K (x - x_r)`) and column order.
pub struct MixedEmbedding<'a> {
    tape: &'a Tape,
    bounds: &'a Bounds,
    params: &'a [f64],
    /// The mixed Jacobian's variable order (default natural).
    order: Option<&'a [usize]>,
    /// The nonzero entries `(l, j, K_lj)` of the gain.
    gain: Vec<(usize, usize, f64)>,
    /// Per state i, the disturbances bounded again on its faces (face mode: tables that read
    /// `x_i`, or read an input while the loop is closed); the others enter with their box bounds.
    face_w: Vec<Vec<usize>>,
    /// The structure of the field's rows (entries off it are exactly 0 in every mixed Jacobian,
    /// so the sums skip them), and the entries of `Mx + Mu K` they read.
    rows: Vec<Row>,
}

/// Row i of the field's structure: the states j != i with `(Mx + Mu K)_ij` not structurally 0
/// (`a`), the diagonal entry if it is not, the inputs (`n + l`) and the disturbances not bounded
/// again on faces (`n + m + k`) that the row reads, as columns of the mixed Jacobian.
struct Row {
    a: Vec<Term>,
    diag: Option<Term>,
    u: Vec<usize>,
    w: Vec<usize>,
}

/// An entry `(Mx + Mu K)_ij` of its row: column `j` and the gain entries `(n + l, K_lj)` of the
/// inputs the row reads.
struct Term {
    j: usize,
    gains: Vec<(usize, f64)>,
}

/// Work arrays of [`MixedEmbedding::eval`].
pub struct MixedWorkspace {
    jac: Scratch<Interval>,
    /// The variables' box (X hulled with x_r, U, W) and centre.
    z: Vec<Interval>,
    c: Vec<f64>,
    /// The mixed Jacobian, `n x (n + m + p)`, and `f(c)`.
    m: Vec<Interval>,
    fc: Vec<Interval>,
    /// The box `[lo, hi]` (hulled per coordinate), `X - x_r` of its hull with `x_r` and of the
    /// box itself, a face and its inputs.
    x: Vec<Interval>,
    dx: Vec<Interval>,
    dxb: Vec<Interval>,
    face: Vec<Interval>,
    uface: Vec<Interval>,
    /// `u_r`, and `x_r`, `u_r` as point boxes (for the bounds at the reference).
    ur: Vec<f64>,
    xr_box: Vec<Interval>,
    ur_box: Vec<Interval>,
    /// Keep the mixed Jacobian of the last call and evaluate only `f(c)` (in floats) at the new
    /// centre: a validated step's candidate stages (any floats do there; the check proves).
    pub frozen: bool,
    cf: Vec<f64>,
    pv: Vec<f64>,
}

/// Work arrays of [`MixedEmbedding::reference_velocity`].
pub struct ReferenceWorkspace {
    ur: Vec<f64>,
    wr: Vec<f64>,
    ub: Vec<Interval>,
    xb: Vec<Interval>,
    v: Vec<f64>,
}

impl MixedWorkspace {
    /// The enclosure of `f(c)` of the last [`MixedEmbedding::eval`] (c = (x_r, u_r, w_r)).
    pub fn f_center(&self) -> &[Interval] {
        &self.fc
    }
}

impl<'a> MixedEmbedding<'a> {
    /// The embedding; `feedback` is `K` (`m x n` row-major), `order` a permutation of the
    /// `n + m + p` variables. Errors name the argument.
    pub fn new(
        tape: &'a Tape,
        bounds: &'a Bounds,
        params: &'a [f64],
        mode: DisturbanceMode,
        feedback: Option<&'a [f64]>,
        order: Option<&'a [usize]>,
    ) -> Result<MixedEmbedding<'a>, String> {
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        if bounds.p() != p {
            return Err(format!("the model has p = {p} disturbances but the bounds give {}", bounds.p()));
        }
        if params.len() != tape.n_params() {
            return Err(format!("the model has {} parameters but {} values were given", tape.n_params(), params.len()));
        }
        bounds.check_coords(n, m).map_err(|e| e.to_string())?;
        if let Some(k) = feedback {
            if k.len() != m * n {
                return Err(format!("feedback must be an m x n = {m} x {n} matrix, got {} entries", k.len()));
            }
            if k.iter().any(|v| !v.is_finite()) {
                return Err("feedback must be finite".into());
            }
        }
        if let Some(o) = order {
            if !jacobian::is_permutation(o, n + m + p) {
                return Err(format!("order must be a permutation of 0..{} (the n + m + p variables)", n + m + p));
            }
        }
        let gain: Vec<(usize, usize, f64)> = feedback
            .map(|k| (0..m * n).filter(|&e| k[e] != 0.0).map(|e| (e / n, e % n, k[e])).collect())
            .unwrap_or_default();
        let face_w: Vec<Vec<usize>> = (0..n)
            .map(|i| {
                (0..p)
                    .filter(|&k| {
                        mode == DisturbanceMode::Face
                            && (bounds.depends_on_state(k, i) || (feedback.is_some() && bounds.depends_on_input(k)))
                    })
                    .collect()
            })
            .collect();
        // output i reads variable j iff its op is among j's dependents (ascending)
        let reads = |i: usize, j: usize| tape.dependents(j).binary_search(&tape.outputs()[i]).is_ok();
        let a_entry = |i: usize, j: usize| reads(i, j) || gain.iter().any(|&(l, jj, _)| jj == j && reads(i, n + l));
        let term = |i: usize, j: usize| Term { j, gains: gain.iter().filter(|&&(l, jj, _)| jj == j && reads(i, n + l)).map(|&(l, _, k)| (n + l, k)).collect() };
        let rows = (0..n)
            .map(|i| Row {
                a: (0..n).filter(|&j| j != i && a_entry(i, j)).map(|j| term(i, j)).collect(),
                diag: a_entry(i, i).then(|| term(i, i)),
                u: (0..m).filter(|&l| reads(i, n + l)).map(|l| n + l).collect(),
                w: (0..p).filter(|&k| reads(i, n + m + k) && !face_w[i].contains(&k)).map(|k| n + m + k).collect(),
            })
            .collect();
        Ok(MixedEmbedding { tape, bounds, params, order, gain, face_w, rows })
    }

    pub fn tape(&self) -> &Tape {
        self.tape
    }
    pub fn bounds(&self) -> &Bounds {
        self.bounds
    }
    pub fn params(&self) -> &[f64] {
        self.params
    }
    pub fn order(&self) -> Option<&[usize]> {
        self.order
    }
    /// The nonzero entries `(l, j, K_lj)` of the gain.
    pub fn gain(&self) -> &[(usize, usize, f64)] {
        &self.gain
    }
    /// The disturbances bounded again on the faces of state `i`.
    pub fn face_disturbances(&self, i: usize) -> &[usize] {
        &self.face_w[i]
    }

    pub fn workspace(&self) -> MixedWorkspace {
        let (n, m, p) = (self.tape.n(), self.tape.m(), self.tape.p());
        let vars = n + m + p;
        let z = Interval::point(0.0);
        MixedWorkspace {
            jac: Scratch::new(self.tape),
            z: vec![z; vars],
            c: vec![0.0; vars],
            m: vec![z; n * vars],
            fc: vec![z; n],
            x: vec![z; n],
            dx: vec![z; n],
            dxb: vec![z; n],
            face: vec![z; n],
            uface: vec![z; m],
            ur: vec![0.0; m],
            xr_box: vec![z; n],
            ur_box: vec![z; m],
            frozen: false,
            cf: vec![0.0; n],
            pv: vec![0.0; self.tape.len()],
        }
    }

    /// The reference's velocity `f(x_r, u_r, w_r)` with `u_r` the midpoint of `u` and `w_r` that of
    /// the bounds at `(x_r, u_r)` (point evaluation).
    pub fn reference_velocity(&self, xr: &[f64], u: &[Interval], t: f64, ws: &mut ReferenceWorkspace, out: &mut [f64]) {
        for (l, b) in u.iter().enumerate() {
            ws.ur[l] = b.mid().clamp(b.lo, b.hi);
            ws.ub[l] = Interval::point(ws.ur[l]);
        }
        for (j, &x) in xr.iter().enumerate() {
            ws.xb[j] = Interval::point(x);
        }
        for k in 0..self.tape.p() {
            let b = self.bounds.eval(k, &ws.xb, &ws.ub);
            ws.wr[k] = b.mid().clamp(b.lo, b.hi);
        }
        self.tape.eval_point_outputs(xr, &ws.ur, &ws.wr, t, self.params, &mut ws.v, out);
    }

    pub fn reference_workspace(&self) -> ReferenceWorkspace {
        let (n, m, p) = (self.tape.n(), self.tape.m(), self.tape.p());
        let z = Interval::point(0.0);
        ReferenceWorkspace { ur: vec![0.0; m], wr: vec![0.0; p], ub: vec![z; m], xb: vec![z; n], v: vec![0.0; self.tape.len()] }
    }

    /// `U = u + K (X - x_r)` (just `u` in open loop).
    pub fn inputs(&self, u: &[Interval], dx: &[Interval], out: &mut [Interval]) {
        // (a loop: m is small, a library copy call costs more)
        debug_assert_eq!(out.len(), u.len(), "inputs: lengths");
        for (o, &ui) in out.iter_mut().zip(u) {
            *o = ui;
        }
        for &(l, j, k) in &self.gain {
            out[l] = out[l].add(dx[j].mul(Interval::point(k)));
        }
    }

    crate::simd::multiversion! {
        /// The field at the box `[lo, hi]` (a coordinate with `lo > hi`, possible inside an
        /// integrator stage, is read as its hull) with reference `xr`, the step's input intervals
        /// `u` at time `t`: the embedding's `dlo`, `dhi`. (The face sums' interval code gains from
        /// the wider builds' encodings; same bits, see `crate::simd`.)
        pub fn eval(
            &self,
            lo: &[f64],
            hi: &[f64],
            xr: &[f64],
            u: &[Interval],
            t: f64,
            ws: &mut MixedWorkspace,
            dlo: &mut [f64],
            dhi: &mut [f64],
        ) => eval_inline, eval_avx2, eval_avx512
    }

    /// The entry `(Mx + Mu K)_ij` of term `t` from row i of the mixed Jacobian.
    #[inline(always)]
    fn entry(row: &[Interval], t: &Term) -> Interval {
        let mut a = row[t.j];
        for &(c, k) in &t.gains {
            a = a.add(row[c].mul(Interval::point(k)));
        }
        a
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn eval_inline(&self, lo: &[f64], hi: &[f64], xr: &[f64], u: &[Interval], t: f64, ws: &mut MixedWorkspace, dlo: &mut [f64], dhi: &mut [f64]) {
        let (n, m, p) = (self.tape.n(), self.tape.m(), self.tape.p());
        let vars = n + m + p;
        // the box (X hulled with x_r for the Jacobian, `X - x_r` of both for the inputs over the
        // box and for the faces), the reference as a point box (for the bounds at it)
        // (every slice cut to n first: the loop then runs without bounds checks)
        let (lo, hi, xr) = (&lo[..n], &hi[..n], &xr[..n]);
        let (wx, wz, wc) = (&mut ws.x[..n], &mut ws.z[..n], &mut ws.c[..n]);
        let (wdx, wdxb, wr) = (&mut ws.dx[..n], &mut ws.dxb[..n], &mut ws.xr_box[..n]);
        for j in 0..n {
            let (x, r) = (Interval::hull_of(lo[j], hi[j]), Interval::point(xr[j]));
            let z = x.hull(r);
            wx[j] = x;
            wz[j] = z;
            wc[j] = xr[j];
            wdx[j] = z.sub(r);
            wdxb[j] = x.sub(r);
            wr[j] = r;
        }
        for l in 0..m {
            ws.ur[l] = u[l].mid().clamp(u[l].lo, u[l].hi);
            ws.ur_box[l] = Interval::point(ws.ur[l]);
            ws.c[n + l] = ws.ur[l];
        }
        // U over the hulled box, and the disturbance bounds over it and at the reference
        let (zx, zu) = ws.z.split_at_mut(n);
        self.inputs(u, &ws.dx, &mut zu[..m]);
        for k in 0..p {
            let at_ref = self.bounds.eval(k, &ws.xr_box, &ws.ur_box);
            let over = self.bounds.eval(k, zx, &zu[..m]).hull(at_ref);
            zu[m + k] = over;
            ws.c[n + m + k] = at_ref.mid().clamp(at_ref.lo, at_ref.hi);
        }
        // the centre lies in the box and the order was checked: only a NaN (a stage of a diverging
        // tube) can fail here, and then the field is NaN, which the integrator reports
        if ws.frozen {
            let (cx, rest) = ws.c.split_at(n);
            let (cu, cw) = rest.split_at(m);
            self.tape.eval_point_outputs(cx, cu, cw, t, self.params, &mut ws.pv, &mut ws.cf);
            for (f, &v) in ws.fc.iter_mut().zip(&ws.cf) {
                *f = Interval::point(v);
            }
        } else if jacobian::mixed(self.tape, &ws.z, &ws.c, self.order, t, self.params, &mut ws.jac, &mut ws.m, Some(&mut ws.fc)).is_err() {
            dlo.fill(f64::NAN);
            dhi.fill(f64::NAN);
            return;
        }
        for (i, r) in self.rows.iter().enumerate() {
            let row = &ws.m[i * vars..(i + 1) * vars];
            // the parts of the field that do not depend on the face: f(c), the open-loop input
            // part Mu (u - u_r), the disturbances not bounded again on faces, and the row's sum
            // over the other coordinates (shared by both faces)
            let mut shared = ws.fc[i];
            for &c in &r.u {
                let ul = u[c - n];
                if ul.lo != ul.hi {
                    shared = shared.add(row[c].mul(ul.sub(Interval::point(ws.c[c]))));
                }
            }
            for &c in &r.w {
                shared = shared.add(row[c].mul(ws.z[c].sub(Interval::point(ws.c[c]))));
            }
            for t in &r.a {
                shared = shared.add(Self::entry(row, t).mul(ws.dxb[t.j]));
            }
            let face_w = &self.face_w[i];
            let Some(diag) = &r.diag else {
                if face_w.is_empty() {
                    // the row does not read x_i: both faces have the same field
                    dlo[i] = shared.lo;
                    dhi[i] = shared.hi;
                    continue;
                }
                self.faces(i, shared, None, lo, hi, xr, u, ws, dlo, dhi);
                continue;
            };
            let a = Self::entry(row, diag);
            if face_w.is_empty() {
                let (l, h) = (lo[i].min(hi[i]), hi[i].max(lo[i]));
                dlo[i] = shared.add(a.mul(Interval::point(l).sub(Interval::point(xr[i])))).lo;
                dhi[i] = shared.add(a.mul(Interval::point(h).sub(Interval::point(xr[i])))).hi;
                continue;
            }
            self.faces(i, shared, Some(a), lo, hi, xr, u, ws, dlo, dhi);
        }
    }

    /// Row i's field on its two faces with the disturbances bounded again on them: `shared`
    /// plus the diagonal term `a (F_i - x_r,i)` plus `Mw (W_F - w_r)` of the face's own bounds
    /// (with feedback, at the face's inputs).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn faces(&self, i: usize, shared: Interval, diag: Option<Interval>, lo: &[f64], hi: &[f64], xr: &[f64], u: &[Interval], ws: &mut MixedWorkspace, dlo: &mut [f64], dhi: &mut [f64]) {
        let (n, m) = (self.tape.n(), self.tape.m());
        let vars = n + m + self.tape.p();
        for (end, upper) in [(lo[i].min(hi[i]), false), (hi[i].max(lo[i]), true)] {
            let d = Interval::point(end).sub(Interval::point(xr[i]));
            let mut f = diag.map_or(shared, |a| shared.add(a.mul(d)));
            ws.face.copy_from_slice(&ws.x);
            ws.face[i] = Interval::point(end);
            let di = ws.dxb[i];
            ws.dxb[i] = d;
            self.inputs(u, &ws.dxb, &mut ws.uface);
            ws.dxb[i] = di;
            for &k in &self.face_w[i] {
                let dw = self.bounds.eval(k, &ws.face, &ws.uface).sub(Interval::point(ws.c[n + m + k]));
                f = f.add(ws.m[i * vars + n + m + k].mul(dw));
            }
            if upper {
                dhi[i] = f.hi;
            } else {
                dlo[i] = f.lo;
            }
        }
    }
}
