//! Posterior means of Gaussian processes on points: the disturbance of a reference roll-out
//! (`reachbox.rta.LQRReference.generate` with `GPMeans`, thesis eqs. 6.17 and 7.7-7.11).
//!
//! A mean is `sum_j alpha_j k(q, X_j)` with the squared-exponential kernel
//! `k = sf exp(-0.5 sum_d ((q_d - X_jd) / l_d)^2)`, times `exp(rate |t - t_j|)` for a
//! time-varying GP, over coordinates `q` of the state, computed as
//! `sum_j a_j exp(rate |t - t_j| - sum_d ((q_d - X_jd) r_d)^2)` with `a_j = sf alpha_j` and
//! `r_d = sqrt(0.5) / l_d` (one `exp` per term). Every term is formed with the same
//! floating-point operations, in the same order, as the traced expressions of `GPMeans` (so a
//! roll-out gives the same bits as the traced closed loop would), but over the observations only:
//! no padding to a capacity, no re-tracing when observations arrive.

/// A GP input coordinate: a state, or `sum w_i x_i` (accumulated from 0 in term order).
#[derive(Clone, Debug, PartialEq)]
pub enum MeanCoord {
    State(usize),
    Linear(Vec<(usize, f64)>),
}

impl MeanCoord {
    #[inline]
    fn value(&self, x: &[f64]) -> f64 {
        match self {
            MeanCoord::State(j) => x[*j],
            MeanCoord::Linear(terms) => terms.iter().fold(0.0, |s, &(j, w)| s + x[j] * w),
        }
    }

    fn max_state(&self) -> Option<usize> {
        match self {
            MeanCoord::State(j) => Some(*j),
            MeanCoord::Linear(terms) => terms.iter().map(|t| t.0).max(),
        }
    }
}

/// The mean of one GP, written to disturbance `w`.
#[derive(Clone, Debug)]
pub struct MeanPart {
    pub w: usize,
    pub coords: Vec<MeanCoord>,
    /// Length scale per coordinate.
    pub length_scales: Vec<f64>,
    pub signal_variance: f64,
    /// Observation inputs, row-major (observations x coordinates).
    pub centers: Vec<f64>,
    pub alpha: Vec<f64>,
    /// Time-varying GPs: `0.5 ln(1 - eps)` and the observation times.
    pub decay: Option<(f64, Vec<f64>)>,
}

/// The means of all `p` disturbances: GP parts and constants (the others).
#[derive(Clone, Debug)]
pub struct PosteriorMeans {
    p: usize,
    constants: Vec<(usize, f64)>,
    parts: Vec<MeanPart>,
    /// Per part the weights `a_j = sf alpha_j` and the factors `r_d = sqrt(0.5) / l_d`.
    scaled: Vec<(Vec<f64>, Vec<f64>)>,
    /// Coordinate values of the current query (scratch).
    q: Vec<f64>,
}

impl PosteriorMeans {
    /// Checks the shapes: every disturbance once, finite data, positive length scales.
    pub fn new(p: usize, constants: Vec<(usize, f64)>, parts: Vec<MeanPart>) -> Result<Self, String> {
        let mut seen = vec![false; p];
        let mut mark = |k: usize| -> Result<(), String> {
            if k >= p || seen[k] {
                return Err(format!("disturbance {k} is out of range (p = {p}) or given twice"));
            }
            seen[k] = true;
            Ok(())
        };
        for &(k, v) in &constants {
            mark(k)?;
            if !v.is_finite() {
                return Err(format!("the constant mean of disturbance {k} is not finite"));
            }
        }
        let mut width = 0;
        for part in &parts {
            mark(part.w)?;
            let d = part.coords.len();
            let nobs = part.alpha.len();
            if d == 0 || part.length_scales.len() != d || part.centers.len() != nobs * d {
                return Err(format!("disturbance {}: {d} coordinates need {d} length scales and {nobs} x {d} centres", part.w));
            }
            if part.length_scales.iter().any(|l| !(l.is_finite() && *l > 0.0)) || !part.signal_variance.is_finite() {
                return Err(format!("disturbance {}: length scales must be positive and the signal variance finite", part.w));
            }
            if part.centers.iter().chain(&part.alpha).any(|v| !v.is_finite()) {
                return Err(format!("disturbance {}: the observations and weights must be finite", part.w));
            }
            if let Some((rate, times)) = &part.decay {
                if !rate.is_finite() || times.len() != nobs || times.iter().any(|v| !v.is_finite()) {
                    return Err(format!("disturbance {}: a finite decay rate and one finite time per observation", part.w));
                }
            }
            if let MeanCoord::Linear(terms) = &part.coords[0] {
                if terms.is_empty() {
                    return Err(format!("disturbance {}: a linear coordinate needs terms", part.w));
                }
            }
            width = width.max(d);
        }
        if let Some(k) = seen.iter().position(|s| !s) {
            return Err(format!("disturbance {k} has neither a GP nor a constant mean"));
        }
        let scaled = parts
            .iter()
            .map(|part| {
                let a = part.alpha.iter().map(|&a| part.signal_variance * a).collect();
                (a, part.length_scales.iter().map(|&l| 0.5f64.sqrt() / l).collect())
            })
            .collect();
        Ok(PosteriorMeans { p, constants, parts, scaled, q: vec![0.0; width] })
    }

    pub fn p(&self) -> usize {
        self.p
    }

    /// The largest state index a coordinate reads (None: no GP part).
    pub fn max_state(&self) -> Option<usize> {
        self.parts.iter().flat_map(|p| p.coords.iter().filter_map(|c| c.max_state())).max()
    }

    /// The `p` means at state `x` and time `t`, into `out`.
    pub fn eval(&mut self, x: &[f64], t: f64, out: &mut [f64]) {
        for &(k, v) in &self.constants {
            out[k] = v;
        }
        for (part, (weights, r)) in self.parts.iter().zip(&self.scaled) {
            let d = part.coords.len();
            for (q, c) in self.q.iter_mut().zip(&part.coords) {
                *q = c.value(x);
            }
            // (the traced sums start from their first term, not from 0)
            let mut mean = 0.0;
            for (j, &a) in weights.iter().enumerate() {
                let c = &part.centers[j * d..(j + 1) * d];
                let s = (self.q[0] - c[0]) * r[0];
                let mut d2 = s * s;
                for i in 1..d {
                    let s = (self.q[i] - c[i]) * r[i];
                    d2 += s * s;
                }
                let e = match &part.decay {
                    Some((rate, times)) => (t - times[j]).abs() * rate - d2,
                    None => -d2,
                };
                let term = a * e.exp();
                mean = if j == 0 { term } else { mean + term };
            }
            out[part.w] = mean;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One GP on x1, one constant, one time-varying GP on 0.5 x0 + x1: against the formula.
    #[test]
    fn means_are_the_kernel_sums() {
        let parts = vec![
            MeanPart { w: 0, coords: vec![MeanCoord::State(1)], length_scales: vec![0.5], signal_variance: 2.0,
                       centers: vec![0.0, 1.0], alpha: vec![0.3, -0.2], decay: None },
            MeanPart { w: 2, coords: vec![MeanCoord::Linear(vec![(0, 0.5), (1, 1.0)])], length_scales: vec![1.0],
                       signal_variance: 1.0, centers: vec![0.2], alpha: vec![1.5], decay: Some((-0.1, vec![0.5])) },
        ];
        let mut m = PosteriorMeans::new(3, vec![(1, 0.7)], parts).unwrap();
        let (x, t) = ([0.4, 0.6], 2.0);
        let mut out = [0.0; 3];
        m.eval(&x, t, &mut out);
        let se = |q: f64, c: f64, l: f64, sf: f64| sf * (-0.5 * ((q - c) / l).powi(2)).exp();
        let w0 = 0.3 * se(0.6, 0.0, 0.5, 2.0) - 0.2 * se(0.6, 1.0, 0.5, 2.0);
        let w2 = 1.5 * se(0.5 * 0.4 + 0.6, 0.2, 1.0, 1.0) * (-0.1 * (2.0f64 - 0.5).abs()).exp();
        assert!((out[0] - w0).abs() < 1e-15 && out[1] == 0.7 && (out[2] - w2).abs() < 1e-15, "{out:?}");
        assert_eq!(m.max_state(), Some(1));
        // every disturbance exactly once
        assert!(PosteriorMeans::new(3, vec![(1, 0.7)], vec![]).is_err());
        assert!(PosteriorMeans::new(1, vec![(0, 0.7), (0, 0.1)], vec![]).is_err());
        let bad = MeanPart { w: 0, coords: vec![MeanCoord::State(0)], length_scales: vec![0.0], signal_variance: 1.0,
                             centers: vec![0.0], alpha: vec![1.0], decay: None };
        assert!(PosteriorMeans::new(1, vec![], vec![bad]).is_err());
    }
}
