//! reachbox-core: the pure-Rust engine of reachbox.
//!
//! * [`interval`]: sound intervals with outward rounding and elementary functions.
//! * [`decomp`]: tight oriented decomposition functions `d_sin`, `d_cos`, `d_mul` (thesis 2.76-2.77).
//! * [`tape`]: compiled models (SSA op lists) evaluated on points and intervals.
//! * [`deriv`]: forward-mode derivatives (dual numbers over points and intervals), point, interval
//!   and mixed Jacobians.
//! * [`bounds`]: disturbance-bound providers, constant or gridded with range-min/max queries.
//! * [`embed`]: the face-based embedding vector field (Theorems 1 and 5).
//! * [`integrate`]: Euler / RK4 tubes, point simulation and rayon batches (lock-step lanes).
//! * [`simd`]: run-time choice of the instruction set for the lane loops.
//! * [`margins`]: box-obstacle separation margins of a tube (tube MPC's `Avoid`).
//! * [`means`]: GP posterior means on points (the disturbance of reference roll-outs).

pub mod bounds;
pub mod decomp;
pub mod deriv;
pub mod embed;
pub mod integrate;
pub mod interval;
pub mod margins;
pub mod means;
pub mod simd;
pub mod names;
pub mod ops;
pub mod tape;
#[cfg(test)]
mod testing;

pub use bounds::{Bounds, Component, Coord, GridTable};
pub use embed::{DisturbanceMode, Embedding};
pub use integrate::{reach, reach_batch, reach_lanes, simulate, BatchItem, Inputs, Method, Problem, ReachSpec, Record, TubeData, Watch};
pub use interval::Interval;
pub use tape::{Op, Tape};
