//! Disturbance-bound providers: the gamma functions of Assumption 1 as data.
//!
//! Each disturbance component is either a constant interval or a [`GridTable`]: lower and upper
//! values on the nodes of a rectilinear grid over a few chosen state or input coordinates. The
//! tables are built (by `reachbox.gp`) so that the min / max over the corner nodes of a grid cell
//! bounds the disturbance on the whole cell; a query box is answered with the min of the lower
//! table and the max of the upper table over all nodes of the cells that touch it. That is exactly
//! Theorem 7's grid minimum, answered in O(2^d) with a d-dimensional sparse table (no scanning).

use crate::interval::Interval;
use std::fmt;
use std::sync::{Arc, OnceLock};

/// A coordinate a table is indexed by: state `x[i]`, input `u[i]`, or a linear output
/// `sum_j c_j x[j]` of the state (e.g. a position that is a combination of the eigen-coordinates
/// a closed loop is written in); its interval over a box is evaluated with outward rounding.
#[derive(Clone, Debug, PartialEq)]
pub enum Coord {
    X(u32),
    U(u32),
    Lin(Vec<(u32, f64)>),
}

impl Coord {
    /// A state or input coordinate by name: `"x2"`, `"u0"`.
    pub fn parse(name: &str) -> Result<Coord, BoundsError> {
        let bad = || BoundsError::Values {
            why: format!(
                "coordinate {name:?}: expected 'x<i>' or 'u<i>' (e.g. 'x2', 'u0'), a tuple ('x', 2), or an rb.LinearCoord"
            )
            .replace('"', "'"),
        };
        let (kind, index) = name.trim().split_at_checked(1).ok_or_else(bad)?;
        let i: u32 = if index.bytes().all(|b| b.is_ascii_digit()) { index.parse().map_err(|_| bad())? } else { return Err(bad()) };
        match kind {
            "x" => Ok(Coord::X(i)),
            "u" => Ok(Coord::U(i)),
            _ => Err(bad()),
        }
    }

    /// The linear output `sum c_j x_j` of the `(j, c_j)` terms: at least one, finite coefficients.
    pub fn linear(terms: Vec<(u32, f64)>) -> Result<Coord, BoundsError> {
        if terms.is_empty() {
            return Err(BoundsError::Values { why: "LinearCoord: needs at least one nonzero weight".into() });
        }
        if terms.iter().any(|t| !t.1.is_finite()) {
            return Err(BoundsError::Values { why: "LinearCoord: weights must be finite".into() });
        }
        Ok(Coord::Lin(terms))
    }

    /// The coordinate's interval over the box with state intervals `x` and input intervals `u`.
    #[inline]
    pub fn interval(&self, x: &[Interval], u: &[Interval]) -> Interval {
        match self {
            Coord::X(i) => x[*i as usize],
            Coord::U(i) => u[*i as usize],
            Coord::Lin(terms) => {
                terms.iter().fold(Interval::point(0.0), |acc, &(j, c)| acc.add(Interval::point(c).mul(x[j as usize])))
            }
        }
    }

    /// Does the coordinate read state `x[j]`?
    pub fn reads_state(&self, j: usize) -> bool {
        match self {
            Coord::X(i) => *i as usize == j,
            Coord::U(_) => false,
            Coord::Lin(terms) => terms.iter().any(|&(i, _)| i as usize == j),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum BoundsError {
    Axis { dim: usize, why: &'static str },
    Shape { expected: usize, got: usize },
    Values { why: String },
    NoDims,
}

impl fmt::Display for BoundsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BoundsError::Axis { dim, why } => write!(f, "grid axis {dim}: {why}"),
            BoundsError::Shape { expected, got } => {
                write!(f, "table has {got} values but the grid has {expected} nodes")
            }
            BoundsError::Values { why } => write!(f, "{why}"),
            BoundsError::NoDims => write!(f, "a grid table needs at least one coordinate"),
        }
    }
}

impl std::error::Error for BoundsError {}

/// Range-min (or max) over axis-aligned index blocks of a d-dimensional array, O(1) per query
/// (2^d lookups). Level tuple `L` holds the min over blocks of extent `2^L[k]` along axis k.
#[derive(Clone, Debug)]
struct SparseTable {
    shape: Vec<usize>,
    nlev: Vec<usize>,
    /// Per level combination the min (max) over blocks of 2^lev nodes along each axis, built on
    /// the first query that needs it: a tube's boxes span a few cells, so of a table rebuilt at
    /// every recomputation (ch. 7: four per plan over 881 nodes) only the low levels are read.
    tables: Vec<OnceLock<Vec<f64>>>,
    take_min: bool,
}

fn floor_log2(x: usize) -> usize {
    (usize::BITS - 1 - x.leading_zeros()) as usize
}

impl SparseTable {
    fn new(shape: &[usize], data: &[f64], take_min: bool) -> SparseTable {
        let nlev: Vec<usize> = shape.iter().map(|&s| floor_log2(s) + 1).collect();
        let nlevels: usize = nlev.iter().product();
        let tables: Vec<OnceLock<Vec<f64>>> = (0..nlevels).map(|_| OnceLock::new()).collect();
        tables[0].set(data.to_vec()).expect("a fresh cell");
        SparseTable { shape: shape.to_vec(), nlev, tables, take_min }
    }

    /// The table of level combination `li` (flattened over `nlev`), built from the one a level
    /// down along its first non-zero axis if no query has needed it yet.
    #[inline]
    fn table(&self, li: usize) -> &[f64] {
        match self.tables[li].get() {
            Some(t) => t,
            None => self.tables[li].get_or_init(|| self.build(li)),
        }
    }

    #[cold]
    fn build(&self, li: usize) -> Vec<f64> {
        let (shape, nlev) = (&self.shape, &self.nlev);
        let d = shape.len();
        let take_min = self.take_min;
        let comb = |a: f64, b: f64| if take_min { a.min(b) } else { a.max(b) };
        let lev = unflatten(li, nlev);
        // Extend along the first axis with a non-zero level from the table one level down.
        let k = (0..d).find(|&k| lev[k] > 0).expect("level 0 is built at construction");
        let mut prev_lev = lev.clone();
        prev_lev[k] -= 1;
        let prev = self.table(flatten(&prev_lev, nlev));
        let prev_shape: Vec<usize> = (0..d).map(|i| shape[i] + 1 - (1 << prev_lev[i])).collect();
        let cur_shape: Vec<usize> = (0..d).map(|i| shape[i] + 1 - (1 << lev[i])).collect();
        let half = 1usize << prev_lev[k];
        // prev and cur differ only along axis k: view both as outer x mid x inner blocks
        let outer: usize = cur_shape[..k].iter().product();
        let inner: usize = cur_shape[k + 1..].iter().product();
        let (mid, pmid) = (cur_shape[k], prev_shape[k]);
        let mut cur = vec![0.0; outer * mid * inner];
        if inner == 1 {
            // (the last axis, e.g. every 1-D table: one contiguous run per outer index; slicing
            // per element cost ~5 ns each, most of a table's build)
            for o in 0..outer {
                let (src, dst) = (o * pmid, o * mid);
                let (a, b) = (&prev[src..src + mid], &prev[src + half..src + half + mid]);
                for ((c, &x), &y) in cur[dst..dst + mid].iter_mut().zip(a).zip(b) {
                    *c = comb(x, y);
                }
            }
            return cur;
        }
        for o in 0..outer {
            for i in 0..mid {
                let src = (o * pmid + i) * inner;
                let dst = (o * mid + i) * inner;
                let (a, b) = (&prev[src..src + inner], &prev[src + half * inner..src + half * inner + inner]);
                for ((c, &x), &y) in cur[dst..dst + inner].iter_mut().zip(a).zip(b) {
                    *c = comb(x, y);
                }
            }
        }
        cur
    }

    /// Min (max) over the index block `lo[k] ..= hi[k]` along every axis.
    fn query(&self, lo: &[usize], hi: &[usize]) -> f64 {
        let d = self.shape.len();
        let mut lev = [0usize; MAX_DIMS];
        let mut starts = [[0usize; 2]; MAX_DIMS];
        for k in 0..d {
            let l = floor_log2(hi[k] - lo[k] + 1);
            lev[k] = l;
            starts[k] = [lo[k], hi[k] + 1 - (1 << l)];
        }
        let table = self.table(flatten(&lev[..d], &self.nlev));
        let mut acc = if self.take_min { f64::INFINITY } else { f64::NEG_INFINITY };
        for corner in 0..(1usize << d) {
            let mut off = 0;
            let mut stride = 1;
            for k in (0..d).rev() {
                let ext = self.shape[k] + 1 - (1 << lev[k]);
                off += starts[k][corner >> k & 1] * stride;
                stride *= ext;
            }
            let v = table[off];
            acc = if self.take_min { acc.min(v) } else { acc.max(v) };
        }
        acc
    }
}

/// The lower table's min and the upper table's max over one index block (`lo[k] ..= hi[k]` per
/// axis) of two tables of one shape: the block's level and corner offsets computed once for both
/// (the values of `lower.query`, `upper.query`; the tube's hot loop asks once per face and stage).
#[inline]
fn query_pair(lower: &SparseTable, upper: &SparseTable, lo: &[usize], hi: &[usize]) -> (f64, f64) {
    let shape = &lower.shape;
    let d = shape.len();
    let level = |k: usize| floor_log2(hi[k] - lo[k] + 1);
    match d {
        1 => {
            let l = level(0);
            let (a, b) = (lo[0], hi[0] + 1 - (1 << l));
            let (tl, tu) = (lower.table(l), upper.table(l));
            (tl[a].min(tl[b]), tu[a].max(tu[b]))
        }
        2 => {
            let (l0, l1) = (level(0), level(1));
            let t = l0 * lower.nlev[1] + l1;
            let stride = shape[1] + 1 - (1 << l1);
            let (a0, b0) = (lo[0] * stride, (hi[0] + 1 - (1 << l0)) * stride);
            let (a1, b1) = (lo[1], hi[1] + 1 - (1 << l1));
            let (tl, tu) = (lower.table(t), upper.table(t));
            (
                tl[a0 + a1].min(tl[a0 + b1]).min(tl[b0 + a1]).min(tl[b0 + b1]),
                tu[a0 + a1].max(tu[a0 + b1]).max(tu[b0 + a1]).max(tu[b0 + b1]),
            )
        }
        _ => (lower.query(lo, hi), upper.query(lo, hi)),
    }
}

/// Row-major flattening (last axis fastest).
fn flatten(idx: &[usize], shape: &[usize]) -> usize {
    idx.iter().zip(shape).fold(0, |acc, (&i, &s)| acc * s + i)
}
fn unflatten(mut f: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for k in (0..shape.len()).rev() {
        idx[k] = f % shape[k];
        f /= shape[k];
    }
    idx
}
#[cfg(test)]
fn increment(idx: &mut [usize], shape: &[usize]) {
    for k in (0..shape.len()).rev() {
        idx[k] += 1;
        if idx[k] < shape[k] {
            return;
        }
        idx[k] = 0;
    }
}

/// Most coordinates a single table may depend on (queries cost 2^d lookups).
pub const MAX_DIMS: usize = 6;

/// One grid axis: its nodes, and for (numerically) uniform axes the origin and inverse spacing
/// used to find a node by arithmetic instead of binary search.
#[derive(Clone, Debug)]
struct Axis {
    nodes: Vec<f64>,
    uniform: Option<(f64, f64)>,
}

impl Axis {
    fn new(nodes: Vec<f64>) -> Axis {
        let n = nodes.len();
        let h = (nodes[n - 1] - nodes[0]) / (n - 1) as f64;
        let uniform = nodes
            .iter()
            .enumerate()
            .all(|(i, &v)| (v - (nodes[0] + i as f64 * h)).abs() <= 1e-9 * h)
            .then_some((nodes[0], 1.0 / h));
        Axis { nodes, uniform }
    }

    /// Number of nodes `< q` (`strict`) or `<= q`, exactly as `partition_point` would count them:
    /// an arithmetic guess on uniform axes, corrected against the stored nodes.
    #[inline]
    fn count_below(&self, q: f64, strict: bool) -> usize {
        let ax = &self.nodes;
        let below = |v: f64| if strict { v < q } else { v <= q };
        match self.uniform {
            Some((a0, inv_h)) => {
                let g = (q - a0) * inv_h; // a guess: truncation, no libm floor call
                // (an infinite end, possible inside an integrator stage, must not overflow)
                let mut c = if g < 0.0 {
                    0
                } else if g < ax.len() as f64 {
                    (g as usize + 1).min(ax.len())
                } else {
                    ax.len()
                };
                while c > 0 && !below(ax[c - 1]) {
                    c -= 1;
                }
                while c < ax.len() && below(ax[c]) {
                    c += 1;
                }
                c
            }
            None => ax.partition_point(|&v| below(v)),
        }
    }
}

/// Lower / upper disturbance values on a rectilinear grid over a few coordinates.
#[derive(Clone, Debug)]
pub struct GridTable {
    coords: Vec<Coord>,
    axes: Vec<Axis>,
    lower: SparseTable,
    upper: SparseTable,
    /// The node values (row-major), for the witness nodes of sensitivities.
    values: (Vec<f64>, Vec<f64>),
    /// Bounds used for the part of a query outside the grid.
    outside: Interval,
    /// Derivatives of the node values with respect to named parameters (e.g. the multipliers
    /// beta of `mean -/+ beta std`), for tube sensitivities.
    slopes: Vec<TableSlope>,
}

/// `d lower / d theta` and `d upper / d theta` at every node (row-major, like the values) for
/// the parameter named `name`.
#[derive(Clone, Debug)]
pub struct TableSlope {
    pub name: String,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
}

impl GridTable {
    /// `lower` / `upper` are row-major over the axes (last axis fastest). Axes must be strictly
    /// increasing and finite, values finite with `lower <= upper` at every node.
    pub fn new(
        coords: Vec<Coord>,
        axes: Vec<Vec<f64>>,
        lower: &[f64],
        upper: &[f64],
        outside: Interval,
    ) -> Result<GridTable, BoundsError> {
        let d = axes.len();
        if d == 0 {
            return Err(BoundsError::NoDims);
        }
        if coords.len() != d {
            return Err(BoundsError::Values { why: format!("{} coordinates but {d} grid axes", coords.len()) });
        }
        if d > MAX_DIMS {
            return Err(BoundsError::Values { why: format!("a table may depend on at most {MAX_DIMS} coordinates, got {d}") });
        }
        for (k, ax) in axes.iter().enumerate() {
            if ax.len() < 2 {
                return Err(BoundsError::Axis { dim: k, why: "needs at least 2 nodes" });
            }
            if ax.iter().any(|v| !v.is_finite()) {
                return Err(BoundsError::Axis { dim: k, why: "nodes must be finite" });
            }
            if ax.windows(2).any(|p| p[0] >= p[1]) {
                return Err(BoundsError::Axis { dim: k, why: "nodes must be strictly increasing" });
            }
        }
        let shape: Vec<usize> = axes.iter().map(|a| a.len()).collect();
        let total: usize = shape.iter().product();
        for t in [lower, upper] {
            if t.len() != total {
                return Err(BoundsError::Shape { expected: total, got: t.len() });
            }
        }
        // a node by its index along each axis (row-major), for messages
        let node = |mut i: usize| {
            let mut ix = vec![0; d];
            for k in (0..d).rev() {
                ix[k] = i % shape[k];
                i /= shape[k];
            }
            format!("({})", ix.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", "))
        };
        for (i, (&l, &u)) in lower.iter().zip(upper).enumerate() {
            if l.is_nan() || u.is_nan() {
                let which = if l.is_nan() { "lower" } else { "upper" };
                return Err(BoundsError::Values { why: format!("{which} is NaN at node {}", node(i)) });
            }
            if l > u {
                return Err(BoundsError::Values { why: format!("lower > upper at node {} ({l} > {u})", node(i)) });
            }
        }
        Ok(GridTable {
            coords,
            axes: axes.into_iter().map(Axis::new).collect(),
            lower: SparseTable::new(&shape, lower, true),
            upper: SparseTable::new(&shape, upper, false),
            outside,
            slopes: vec![],
            values: (lower.to_vec(), upper.to_vec()),
        })
    }

    /// The table with the derivatives of its node values with respect to named parameters
    /// (finite, one value per node, distinct names).
    pub fn with_slopes(mut self, slopes: Vec<TableSlope>) -> Result<GridTable, BoundsError> {
        let total = self.values.0.len();
        for (k, sl) in slopes.iter().enumerate() {
            if slopes[..k].iter().any(|o| o.name == sl.name) {
                return Err(BoundsError::Values { why: format!("slope parameter {:?} given twice", sl.name) });
            }
            for t in [&sl.lower, &sl.upper] {
                if t.len() != total {
                    return Err(BoundsError::Shape { expected: total, got: t.len() });
                }
                if t.iter().any(|v| !v.is_finite()) {
                    return Err(BoundsError::Values { why: format!("slopes of {:?} must be finite", sl.name) });
                }
            }
        }
        self.slopes = slopes;
        Ok(self)
    }

    pub fn slopes(&self) -> &[TableSlope] {
        &self.slopes
    }

    /// The node index ranges (`lo[k] ..= hi[k]` per axis) a query box meets, whether it is partly
    /// outside the grid; `None` when it is wholly outside (or NaN) along some axis.
    #[inline]
    fn node_range(&self, iv: impl Fn(&Coord) -> Interval) -> Option<([usize; MAX_DIMS], [usize; MAX_DIMS], bool)> {
        let d = self.axes.len();
        let mut lo = [0usize; MAX_DIMS];
        let mut hi = [0usize; MAX_DIMS];
        let mut partly_outside = false;
        for k in 0..d {
            let q = iv(&self.coords[k]);
            let axis = &self.axes[k];
            let ax = &axis.nodes;
            let last = ax.len() - 1;
            if !(q.lo <= ax[last] && q.hi >= ax[0]) || q.lo.is_nan() || q.hi.is_nan() {
                return None; // wholly outside along this axis
            }
            if q.lo < ax[0] || q.hi > ax[last] {
                partly_outside = true;
            }
            // Corner nodes of every cell meeting the closed interval [q.lo, q.hi] (a query exactly
            // on a node meets the cells on both sides of it).
            lo[k] = axis.count_below(q.lo, true).saturating_sub(1);
            hi[k] = axis.count_below(q.hi, false).min(last);
        }
        Some((lo, hi, partly_outside))
    }

    /// The nodes (row-major indices) where the query's lower and upper ends are attained (the
    /// first in row-major order on ties), `None` where the outside bounds are.
    pub fn witness_nodes(&self, x: &[Interval], u: &[Interval]) -> [Option<usize>; 2] {
        let Some((lo, hi, partly)) = self.node_range(|c| c.interval(x, u)) else { return [None, None] };
        let d = self.axes.len();
        let shape: Vec<usize> = self.axes.iter().map(|a| a.nodes.len()).collect();
        let mut idx: Vec<usize> = lo[..d].to_vec();
        let (mut best_lo, mut best_hi) = ((f64::INFINITY, 0usize), (f64::NEG_INFINITY, 0usize));
        loop {
            let f = flatten(&idx, &shape);
            if self.values.0[f] < best_lo.0 {
                best_lo = (self.values.0[f], f);
            }
            if self.values.1[f] > best_hi.0 {
                best_hi = (self.values.1[f], f);
            }
            // next index of the block, last axis fastest
            let mut k = d;
            loop {
                if k == 0 {
                    let out = |b: (f64, usize), o: f64, below: bool| {
                        // the outside bounds attain the end when they are at least as extreme
                        let outside_wins = partly && if below { o <= b.0 } else { o >= b.0 };
                        (!outside_wins).then_some(b.1)
                    };
                    return [out(best_lo, self.outside.lo, true), out(best_hi, self.outside.hi, false)];
                }
                k -= 1;
                if idx[k] < hi[k] {
                    idx[k] += 1;
                    break;
                }
                idx[k] = lo[k];
            }
        }
    }

    pub fn coords(&self) -> &[Coord] {
        &self.coords
    }

    /// Bounds over the box with state intervals `x` and input intervals `u`.
    #[inline]
    pub fn query(&self, x: &[Interval], u: &[Interval]) -> Interval {
        self.query_with(|c| c.interval(x, u))
    }

    /// Bounds over the box whose coordinate intervals `iv(c)` gives.
    pub fn query_with(&self, iv: impl Fn(&Coord) -> Interval) -> Interval {
        let d = self.axes.len();
        let Some((lo, hi, partly_outside)) = self.node_range(iv) else { return self.outside };
        let (l, h) = query_pair(&self.lower, &self.upper, &lo[..d], &hi[..d]);
        let r = Interval { lo: l, hi: h };
        if partly_outside {
            r.hull(self.outside)
        } else {
            r
        }
    }
}

/// One disturbance component's bounds.
#[derive(Clone, Debug)]
pub enum Component {
    Constant(Interval),
    /// Shared: the binding builds a table once and many bound sets may hold it.
    Table(Arc<GridTable>),
}

/// Bounds for all `p` disturbance components.
#[derive(Clone, Debug)]
pub struct Bounds {
    comps: Vec<Component>,
    /// The tables' slope parameters, by first appearance, and per component the index of each of
    /// its table's slopes in that list.
    params: Vec<String>,
    slot: Vec<Vec<usize>>,
}

impl Bounds {
    pub fn new(comps: Vec<Component>) -> Bounds {
        let mut params: Vec<String> = vec![];
        let slot = comps
            .iter()
            .map(|c| match c {
                Component::Constant(_) => vec![],
                Component::Table(t) => t
                    .slopes
                    .iter()
                    .map(|sl| match params.iter().position(|p| *p == sl.name) {
                        Some(i) => i,
                        None => {
                            params.push(sl.name.clone());
                            params.len() - 1
                        }
                    })
                    .collect(),
            })
            .collect();
        Bounds { comps, params, slot }
    }
    pub fn constant(b: &[Interval]) -> Bounds {
        Bounds::new(b.iter().map(|&i| Component::Constant(i)).collect())
    }
    /// The names of the tables' slope parameters (directions of tube sensitivities).
    pub fn param_names(&self) -> &[String] {
        &self.params
    }
    /// The derivatives of component k's lower and upper bounds over the box with respect to the
    /// slope parameters (`out[e][q]`, `q` indexing [`Bounds::param_names`]): the slopes at the
    /// nodes where the query's ends are attained (0 where the bounds are constant). Returns
    /// whether any is nonzero.
    pub fn slopes(&self, k: usize, x: &[Interval], u: &[Interval], out: [&mut [f64]; 2]) -> bool {
        let Component::Table(t) = &self.comps[k] else { return false };
        if t.slopes.is_empty() {
            return false;
        }
        let w = t.witness_nodes(x, u);
        let mut any = false;
        for (e, o) in out.into_iter().enumerate() {
            o.fill(0.0);
            if let Some(node) = w[e] {
                for (sl, &q) in t.slopes.iter().zip(&self.slot[k]) {
                    o[q] = if e == 0 { sl.lower[node] } else { sl.upper[node] };
                    any |= o[q] != 0.0;
                }
            }
        }
        any
    }
    pub fn p(&self) -> usize {
        self.comps.len()
    }
    pub fn components(&self) -> &[Component] {
        &self.comps
    }
    /// Per component: `None` if constant, the coordinates of its table otherwise (what an
    /// embedding's [`crate::embed::Plan`] depends on).
    pub fn structure(&self) -> Vec<Option<Vec<Coord>>> {
        self.comps
            .iter()
            .map(|c| match c {
                Component::Constant(_) => None,
                Component::Table(t) => Some(t.coords.clone()),
            })
            .collect()
    }
    /// Whether these bounds have `structure` (see [`Bounds::structure`]).
    pub fn has_structure(&self, structure: &[Option<Vec<Coord>>]) -> bool {
        self.comps.len() == structure.len()
            && self.comps.iter().zip(structure).all(|(c, s)| match (c, s) {
                (Component::Constant(_), None) => true,
                (Component::Table(t), Some(coords)) => &t.coords == coords,
                _ => false,
            })
    }
    /// Does component k depend on state coordinate j?
    pub fn depends_on_state(&self, k: usize, j: usize) -> bool {
        match &self.comps[k] {
            Component::Constant(_) => false,
            Component::Table(t) => t.coords.iter().any(|c| c.reads_state(j)),
        }
    }
    /// Does component k read an input coordinate?
    pub fn depends_on_input(&self, k: usize) -> bool {
        match &self.comps[k] {
            Component::Constant(_) => false,
            Component::Table(t) => t.coords.iter().any(|c| matches!(c, Coord::U(_))),
        }
    }
    /// Check that every coordinate a table reads exists.
    pub fn check_coords(&self, n: usize, m: usize) -> Result<(), BoundsError> {
        for (k, c) in self.comps.iter().enumerate() {
            if let Component::Table(t) = c {
                for co in &t.coords {
                    let ok = match co {
                        Coord::X(i) => (*i as usize) < n,
                        Coord::U(i) => (*i as usize) < m,
                        Coord::Lin(terms) => terms.iter().all(|&(i, c)| (i as usize) < n && c.is_finite()),
                    };
                    if !ok {
                        return Err(BoundsError::Values {
                            why: format!("disturbance {k}: table coordinate {co:?} is out of range (n = {n}, m = {m})"),
                        });
                    }
                }
            }
        }
        Ok(())
    }
    /// Bounds of component k over the box with state intervals `x` and input intervals `u`.
    #[inline]
    pub fn eval(&self, k: usize, x: &[Interval], u: &[Interval]) -> Interval {
        match &self.comps[k] {
            Component::Constant(b) => *b,
            Component::Table(t) => t.query(x, u),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_by_name_and_linear_terms() {
        assert_eq!(Coord::parse("x2"), Ok(Coord::X(2)));
        assert_eq!(Coord::parse(" u0 "), Ok(Coord::U(0)));
        for bad in ["", "x", "y2", "x-1", "x+1", "x1a", "xx", "u99999999999"] {
            let e = Coord::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with("coordinate '") && e.contains("expected 'x<i>' or 'u<i>'"), "{bad:?}: {e}");
        }
        assert!(Coord::linear(vec![]).unwrap_err().to_string().contains("nonzero"));
        assert!(Coord::linear(vec![(0, f64::NAN)]).unwrap_err().to_string().contains("finite"));
        assert_eq!(Coord::linear(vec![(1, 2.0)]), Ok(Coord::Lin(vec![(1, 2.0)])));
    }

    fn brute(axes: &[Vec<f64>], vals: &[f64], q: &[Interval], take_min: bool) -> f64 {
        let shape: Vec<usize> = axes.iter().map(|a| a.len()).collect();
        let total: usize = shape.iter().product();
        let mut acc = if take_min { f64::INFINITY } else { f64::NEG_INFINITY };
        let mut idx = vec![0; shape.len()];
        for f in 0..total {
            // a node counts if it is a corner of a cell [ax[c], ax[c+1]] meeting the closed query
            let touches = (0..shape.len()).all(|k| {
                let ax = &axes[k];
                let i = idx[k];
                let cell_touches = |c: usize| c + 1 < ax.len() && ax[c] <= q[k].hi && ax[c + 1] >= q[k].lo;
                cell_touches(i) || (i > 0 && cell_touches(i - 1))
            });
            if touches {
                acc = if take_min { acc.min(vals[f]) } else { acc.max(vals[f]) };
            }
            increment(&mut idx, &shape);
        }
        acc
    }

    #[test]
    fn sparse_table_matches_scan_2d() {
        let ax0: Vec<f64> = (0..13).map(|i| i as f64 * 0.5).collect();
        let ax1: Vec<f64> = (0..7).map(|i| (i * i) as f64).collect();
        let n = ax0.len() * ax1.len();
        let lower: Vec<f64> = (0..n).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect();
        let upper: Vec<f64> = lower.iter().map(|v| v + 3.0 + (v * 0.37).sin()).collect();
        let t = GridTable::new(vec![Coord::X(0), Coord::U(0)], vec![ax0.clone(), ax1.clone()], &lower, &upper, Interval::ENTIRE).unwrap();
        let mut rng = crate::testing::Rng::new(12345);
        let mut rnd = |a: f64, b: f64| rng.uniform(a, b);
        for _ in 0..2000 {
            let (a, b) = (rnd(0.0, 6.0), rnd(0.0, 6.0));
            let (c, d) = (rnd(0.0, 36.0), rnd(0.0, 36.0));
            let q = [Interval::hull_of(a, b), Interval::hull_of(c, d)];
            let r = t.query(&q[..1], &q[1..]);
            assert_eq!(r.lo, brute(&[ax0.clone(), ax1.clone()], &lower, &q, true));
            assert_eq!(r.hi, brute(&[ax0.clone(), ax1.clone()], &upper, &q, false));
        }
    }

    #[test]
    fn paired_queries_are_the_two_tables_queries() {
        // the 1-D and 2-D paths of query_pair against SparseTable::query, every block of small
        // tables (and the general path at 3-D)
        let mut rng = crate::testing::Rng::new(7);
        for shape in [vec![9usize], vec![16], vec![5, 7], vec![8, 3], vec![4, 3, 5]] {
            let n: usize = shape.iter().product();
            let lower: Vec<f64> = (0..n).map(|_| rng.uniform(-5.0, 5.0)).collect();
            let upper: Vec<f64> = lower.iter().map(|v| v + rng.uniform(0.0, 2.0)).collect();
            let (tl, tu) = (SparseTable::new(&shape, &lower, true), SparseTable::new(&shape, &upper, false));
            for _ in 0..500 {
                let (lo, hi): (Vec<usize>, Vec<usize>) = shape
                    .iter()
                    .map(|&s| {
                        let (a, b) = ((rng.uniform(0.0, s as f64) as usize).min(s - 1), (rng.uniform(0.0, s as f64) as usize).min(s - 1));
                        (a.min(b), a.max(b))
                    })
                    .unzip();
                assert_eq!(query_pair(&tl, &tu, &lo, &hi), (tl.query(&lo, &hi), tu.query(&lo, &hi)), "{shape:?} {lo:?} {hi:?}");
            }
        }
    }

    #[test]
    fn sparse_table_matches_scan_1d() {
        // every level of a 1-D table (the contiguous-run build), odd and power-of-two lengths
        for len in [2usize, 3, 64, 65, 1801] {
            let ax: Vec<f64> = (0..len).map(|i| i as f64).collect();
            let lower: Vec<f64> = (0..len).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect();
            let upper: Vec<f64> = lower.iter().map(|v| v + 1.0).collect();
            let t = GridTable::new(vec![Coord::X(0)], vec![ax.clone()], &lower, &upper, Interval::ENTIRE).unwrap();
            let mut rng = crate::testing::Rng::new(len as u64);
            for _ in 0..500 {
                let (a, b) = (rng.uniform(0.0, (len - 1) as f64), rng.uniform(0.0, (len - 1) as f64));
                let q = [Interval::hull_of(a, b)];
                let r = t.query(&q, &[]);
                assert_eq!(r.lo, brute(std::slice::from_ref(&ax), &lower, &q, true));
                assert_eq!(r.hi, brute(std::slice::from_ref(&ax), &upper, &q, false));
            }
        }
    }

    #[test]
    fn levels_are_built_on_demand_in_any_order_and_from_any_thread() {
        // a fresh table holds level 0 only; the widest block first (its levels built
        // recursively), then every block from 4 threads at once on a clone and on the original:
        // the scan's values throughout
        let len = 881usize;
        let ax: Vec<f64> = (0..len).map(|i| i as f64 * 0.5).collect();
        let lower: Vec<f64> = (0..len).map(|i| ((i * 7919) % 211) as f64 - 100.0).collect();
        let upper: Vec<f64> = lower.iter().map(|v| v + 2.0).collect();
        let t = GridTable::new(vec![Coord::X(0)], vec![ax.clone()], &lower, &upper, Interval::ENTIRE).unwrap();
        assert_eq!(t.lower.tables.iter().filter(|c| c.get().is_some()).count(), 1);
        let all = [Interval::hull_of(0.0, ax[len - 1])];
        let r = t.query(&all, &[]);
        assert_eq!((r.lo, r.hi), (brute(std::slice::from_ref(&ax), &lower, &all, true), brute(std::slice::from_ref(&ax), &upper, &all, false)));
        let copy = t.clone();
        std::thread::scope(|s| {
            for k in 0..4u64 {
                let (tab, ax, lower, upper) = (if k % 2 == 0 { &t } else { &copy }, &ax, &lower, &upper);
                s.spawn(move || {
                    let mut rng = crate::testing::Rng::new(100 + k);
                    for _ in 0..300 {
                        let (a, b) = (rng.uniform(0.0, ax[len - 1]), rng.uniform(0.0, ax[len - 1]));
                        let q = [Interval::hull_of(a, b)];
                        let r = tab.query(&q, &[]);
                        assert_eq!(r.lo, brute(std::slice::from_ref(ax), lower, &q, true));
                        assert_eq!(r.hi, brute(std::slice::from_ref(ax), upper, &q, false));
                    }
                });
            }
        });
    }

    #[test]
    fn uniform_axis_lookup_matches_binary_search() {
        let uni = Axis::new((0..2048).map(|i| -10.0 + 20.0 * i as f64 / 2047.0).collect());
        assert!(uni.uniform.is_some());
        let mut rng = crate::testing::Rng::new(7);
        for _ in 0..20000 {
            let r = rng.next();
            let q = -11.0 + 22.0 * r;
            for q in [q, uni.nodes[(r * 2047.0) as usize]] {
                assert_eq!(uni.count_below(q, true), uni.nodes.partition_point(|&v| v < q));
                assert_eq!(uni.count_below(q, false), uni.nodes.partition_point(|&v| v <= q));
            }
        }
        assert!(Axis::new(vec![0.0, 1.0, 3.0]).uniform.is_none());
    }

    #[test]
    fn witness_nodes_attain_the_query_and_carry_the_slopes() {
        // a 2-D table with random values: the node the witness names holds the query's end
        let (nx, ny) = (7usize, 5usize);
        let mut seed = 11u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let lower: Vec<f64> = (0..nx * ny).map(|_| rnd() - 1.0).collect();
        let upper: Vec<f64> = lower.iter().map(|v| v + 1.0 + rnd()).collect();
        let axes = vec![(0..nx).map(|i| i as f64).collect(), (0..ny).map(|i| 0.5 * i as f64).collect()];
        let slope = TableSlope { name: "beta".into(), lower: (0..nx * ny).map(|i| -(i as f64)).collect(), upper: (0..nx * ny).map(|i| i as f64).collect() };
        let t = GridTable::new(vec![Coord::X(0), Coord::X(1)], axes, &lower, &upper, Interval { lo: -5.0, hi: 5.0 })
            .unwrap()
            .with_slopes(vec![slope])
            .unwrap();
        let b = Bounds::new(vec![Component::Constant(Interval { lo: 0.0, hi: 1.0 }), Component::Table(Arc::new(t.clone()))]);
        assert_eq!(b.param_names(), ["beta".to_string()]);
        for _ in 0..500 {
            let (a, c) = (rnd() * 7.0 - 0.5, rnd() * 2.5 - 0.2);
            let x = [Interval { lo: a, hi: a + rnd() * 2.0 }, Interval { lo: c, hi: c + rnd() }];
            let q = t.query(&x, &[]);
            let w = t.witness_nodes(&x, &[]);
            match w[0] {
                Some(i) => assert_eq!(lower[i], q.lo),
                None => assert_eq!(q.lo, -5.0),
            }
            match w[1] {
                Some(i) => assert_eq!(upper[i], q.hi),
                None => assert_eq!(q.hi, 5.0),
            }
            let (mut lo, mut hi) = ([9.0], [9.0]);
            b.slopes(1, &x, &[], [&mut lo, &mut hi]);
            assert_eq!(lo[0], w[0].map_or(0.0, |i| -(i as f64)));
            assert_eq!(hi[0], w[1].map_or(0.0, |i| i as f64));
            assert!(!b.slopes(0, &x, &[], [&mut lo, &mut hi]));
        }
        let dup = TableSlope { name: "beta".into(), lower: vec![0.0; nx * ny], upper: vec![0.0; nx * ny] };
        assert!(t.clone().with_slopes(vec![dup.clone(), dup]).is_err());
    }

    #[test]
    fn query_at_nodes_and_outside() {
        let t = GridTable::new(
            vec![Coord::X(0)],
            vec![vec![0.0, 1.0, 2.0, 3.0]],
            &[0.0, -1.0, 5.0, 2.0],
            &[1.0, 0.0, 6.0, 3.0],
            Interval::ENTIRE,
        )
        .unwrap();
        let q = |a: f64, b: f64| t.query(&[Interval { lo: a, hi: b }], &[]);
        assert_eq!(q(1.0, 1.0), Interval { lo: -1.0, hi: 6.0 }); // on a node: both cells
        assert_eq!(q(0.5, 0.5), Interval { lo: -1.0, hi: 1.0 }); // inside cell 0
        assert_eq!(q(1.2, 1.8), Interval { lo: -1.0, hi: 6.0 });
        assert_eq!(q(0.0, 0.0), Interval { lo: -1.0, hi: 1.0 });
        assert_eq!(q(3.5, 4.0), Interval::ENTIRE);
        assert_eq!(q(2.5, 4.0), Interval::ENTIRE);
        assert!(GridTable::new(vec![Coord::X(0)], vec![vec![0.0, 0.0]], &[0.0, 0.0], &[0.0, 0.0], Interval::ENTIRE).is_err());
        assert!(GridTable::new(vec![Coord::X(0)], vec![vec![0.0, 1.0]], &[1.0, 0.0], &[0.0, 0.0], Interval::ENTIRE).is_err());
    }

    #[test]
    fn linear_coordinate_query_encloses_the_output_range() {
        let ax: Vec<f64> = (0..41).map(|i| -10.0 + 0.5 * i as f64).collect();
        let lower: Vec<f64> = ax.iter().map(|v| v * v - 1.0).collect();
        let upper: Vec<f64> = ax.iter().map(|v| v * v + 1.0).collect();
        let form = Coord::Lin(vec![(0, 0.5), (2, -2.0)]);
        let t = GridTable::new(vec![form.clone()], vec![ax.clone()], &lower, &upper, Interval::ENTIRE).unwrap();
        let x = [Interval { lo: 1.0, hi: 3.0 }, Interval { lo: -100.0, hi: 100.0 }, Interval { lo: -0.5, hi: 0.25 }];
        // 0.5 x0 - 2 x2 ranges over [0.5 - 0.5, 1.5 + 1] = [0, 2.5]
        let y = form.interval(&x, &[]);
        assert!(y.lo <= 0.0 && y.lo > -1e-14 && y.hi >= 2.5 && y.hi < 2.5 + 1e-14);
        assert_eq!(t.query(&x, &[]), t.query_with(|_| Interval { lo: 0.0, hi: 2.5 }).hull(t.query_with(|_| y)));
        let b = Bounds::new(vec![Component::Table(t.into())]);
        assert!(b.depends_on_state(0, 0) && !b.depends_on_state(0, 1) && b.depends_on_state(0, 2));
        assert!(b.check_coords(3, 0).is_ok() && b.check_coords(2, 0).is_err());
    }
}
