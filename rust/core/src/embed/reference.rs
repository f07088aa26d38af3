//! The embedding by its definition, evaluated from scratch: the readable statement of Theorems 1
//! and 5 that every fast path of [`super::Embedding`] is tested against bit for bit.
//!
//! For the box `[lo, hi]`, the lower component i of the embedding is the lower end of the interval
//! extension of `f_i` on the lower face of coordinate i (`x_i` pinned to `lo_i`, every other state
//! over its interval), the upper component the upper end on the upper face. Built from
//! inclusion-monotone interval primitives this is a decomposition function (Assumption 2), so the
//! embedding trajectory bounds every true trajectory (Theorem 1). The disturbance enters as its
//! bounds' interval over the whole box ([`DisturbanceMode::Box`], eq. 2.7) or over the face
//! itself ([`DisturbanceMode::Face`], eq. 2.38, Theorem 5): never looser, since the bounds are
//! inclusion-monotone.

use super::DisturbanceMode;
use crate::bounds::Bounds;
use crate::interval::Interval;
use crate::tape::Tape;

/// `(lower, upper)` components of the embedding of `tape` at the box `[lo, hi]` (ends in either
/// order, as [`Interval::hull_of`]) with inputs `u` over their intervals, at time `t`.
#[allow(clippy::too_many_arguments)]
pub fn embedding(
    tape: &Tape,
    bounds: &Bounds,
    params: &[f64],
    mode: DisturbanceMode,
    lo: &[f64],
    hi: &[f64],
    u: &[Interval],
    t: f64,
) -> (Vec<f64>, Vec<f64>) {
    let n = tape.n();
    let x: Vec<Interval> = lo.iter().zip(hi).map(|(&a, &b)| Interval::hull_of(a, b)).collect();
    let w_box: Vec<Interval> = (0..tape.p()).map(|k| bounds.eval(k, &x, u)).collect();
    let mut v = vec![Interval::point(0.0); tape.len()];
    let (mut dl, mut dh) = (vec![0.0; n], vec![0.0; n]);
    for i in 0..n {
        for (pin, lower) in [(lo[i], true), (hi[i], false)] {
            let mut face = x.clone();
            face[i] = Interval::point(pin);
            let w = match mode {
                DisturbanceMode::Box => w_box.clone(),
                DisturbanceMode::Face => (0..tape.p()).map(|k| bounds.eval(k, &face, u)).collect(),
            };
            tape.eval(&face, u, &w, Interval::point(t), params, &mut v);
            let f = v[tape.outputs()[i] as usize];
            if lower {
                dl[i] = f.lo;
            } else {
                dh[i] = f.hi;
            }
        }
    }
    (dl, dh)
}
