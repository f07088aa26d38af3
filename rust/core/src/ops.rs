//! The op table: every operation a traced model can use, defined once.
//!
//! [`op_table!`] holds one row per op: its variant, wire code, name, the [`TapeValue`] method that
//! computes it, its point rule (on `f64`), its interval rule (on [`Interval`], outward rounded), its
//! derivative rule (a function in `deriv::rules`, generic over points and intervals), the numpy ufuncs the Python tracer maps onto it, whether it is commutative, and (for ops exported as
//! `rb.<name>`) the docstring of the Python function. Everything that enumerates ops is generated
//! from it: [`Op`], [`OPCODES`] and [`OP_INFO`] (read by the binding and by `trace.py`), decoding,
//! operand lists, [`TapeValue`] and its `f64` / [`Interval`] / [`FacePair`] / [`Dual`] implementations,
//! [`apply`] and the fetching dispatch of the hot sweep ([`eval_with`]).
//!
//! Adding an op: one row here, its interval rule in `interval/` (tight, with its mpmath test), its
//! derivative rule in `deriv/rules.rs`, and its point rule where `f64` has none. The engine's specialised kernels (lane rows for `+ - *`,
//! one-sided face groups) fall back to the generic rules for any op they do not know.

use crate::deriv::{rules, Dual, Tangent};
use crate::interval::Interval;

/// Invokes `$m!` with the op table. Leaves (no operand) are fixed and handled by every sweep
/// itself; `binary` and `unary` ops read one or two earlier ops, `unary_k` ops also carry a
/// constant of type `$K` taken from the wire format's `c` (its decoder is [`WireConst`]).
macro_rules! op_table {
    ($m:ident) => {
        $m! {
            leaves {
                // Variant(payload) = code, "name"
                Const(f64) = 0, "const";
                Param(u32) = 1, "param";
                X(u32) = 2, "x";
                U(u32) = 3, "u";
                W(u32) = 4, "w";
                T() = 5, "t";
            }
            binary {
                // Variant = code, "name", method, point rule, interval rule, derivative rule, [numpy ufuncs], commutative, "doc"
                Add = 10, "add", add, std::ops::Add::add, Interval::add, d_add, ["add"], true, "";
                Sub = 11, "sub", sub, std::ops::Sub::sub, Interval::sub, d_sub, ["subtract"], false, "";
                Mul = 12, "mul", mul, std::ops::Mul::mul, Interval::mul, d_mul, ["multiply"], true, "";
                Div = 13, "div", div, std::ops::Div::div, Interval::div, d_div, ["true_divide"], false, "";
                Min = 14, "minimum", min, f64::min, Interval::min, d_min, ["minimum", "fmin"], true,
                    "Elementwise minimum (symbolic inside a model, numpy otherwise).";
                Max = 15, "maximum", max, f64::max, Interval::max, d_max, ["maximum", "fmax"], true,
                    "Elementwise maximum (symbolic inside a model, numpy otherwise).";
            }
            unary {
                // Variant = code, "name", method, point rule, interval rule, derivative rule, [numpy ufuncs], "doc"
                Neg = 20, "neg", neg, std::ops::Neg::neg, Interval::neg, d_neg, ["negative"], "";
                Sqr = 21, "sqr", sqr, point_sqr, Interval::sqr, d_sqr, ["square"], "";
                Sqrt = 24, "sqrt", sqrt, f64::sqrt, Interval::sqrt, d_sqrt, ["sqrt"],
                    "Square root (symbolic inside a model, numpy otherwise).";
                Exp = 25, "exp", exp, f64::exp, Interval::exp, d_exp, ["exp"],
                    "Exponential (symbolic inside a model, numpy otherwise).";
                Log = 26, "log", log, f64::ln, Interval::log, d_log, ["log"],
                    "Natural logarithm (symbolic inside a model, numpy otherwise).";
                Sin = 27, "sin", sin, f64::sin, Interval::sin, d_sin, ["sin"],
                    "Sine (symbolic inside a model, numpy otherwise).";
                Cos = 28, "cos", cos, f64::cos, Interval::cos, d_cos, ["cos"],
                    "Cosine (symbolic inside a model, numpy otherwise).";
                Tan = 29, "tan", tan, f64::tan, Interval::tan, d_tan, ["tan"],
                    "Tangent (symbolic inside a model, numpy otherwise).";
                Atan = 30, "atan", atan, f64::atan, Interval::atan, d_atan, ["arctan"],
                    "Arctangent (symbolic inside a model, numpy otherwise).";
                Tanh = 31, "tanh", tanh, f64::tanh, Interval::tanh, d_tanh, ["tanh"],
                    "Hyperbolic tangent (symbolic inside a model, numpy otherwise).";
                Abs = 32, "abs", abs, f64::abs, Interval::abs, d_abs, ["absolute", "fabs"],
                    "Absolute value (symbolic inside a model, numpy otherwise).";
                Sinh = 33, "sinh", sinh, f64::sinh, Interval::sinh, d_sinh, ["sinh"],
                    "Hyperbolic sine (symbolic inside a model, numpy otherwise).";
                Cosh = 34, "cosh", cosh, f64::cosh, Interval::cosh, d_cosh, ["cosh"],
                    "Hyperbolic cosine (symbolic inside a model, numpy otherwise).";
            }
            unary_k {
                // Variant(constant type) = code, "name", method, point rule, interval rule, derivative rule, sample constant
                PowI(i32) = 22, "powi", powi, f64::powi, Interval::powi, d_powi, 3;
                PowF(f64) = 23, "powf", powf, f64::powf, Interval::powf, d_powf, 0.7;
            }
        }
    };
}

#[inline(always)]
fn point_sqr(x: f64) -> f64 {
    x * x
}

/// A constant an op carries in the wire format's `c` field.
pub trait WireConst: Copy {
    /// `None` when `c` is not a valid constant of this type (the tape reports a bad exponent).
    fn from_wire(c: f64) -> Option<Self>;
}
impl WireConst for i32 {
    fn from_wire(c: f64) -> Option<i32> {
        (c == c.trunc() && c.abs() <= i32::MAX as f64).then_some(c as i32)
    }
}
impl WireConst for f64 {
    fn from_wire(c: f64) -> Option<f64> {
        c.is_finite().then_some(c)
    }
}

/// What the Python side reads of an op (exported as `reachbox._core.OP_INFO`).
#[derive(Clone, Copy, Debug)]
pub struct OpInfo {
    pub name: &'static str,
    pub code: u8,
    /// Earlier ops it reads (0 for leaves).
    pub arity: u8,
    /// Numpy ufuncs that trace to this op.
    pub ufuncs: &'static [&'static str],
    pub commutative: bool,
    /// Docstring of the Python function `rb.<name>`; empty when the op is not exported as one.
    pub doc: &'static str,
}

macro_rules! define_ops {
    (
        leaves { $( $L:ident ( $($LP:ty)? ) = $lcode:literal, $lname:literal; )* }
        binary { $( $B:ident = $bcode:literal, $bname:literal, $bm:ident, $bpt:path, $biv:path, $bd:ident, [$($bu:literal),*], $bcomm:literal, $bdoc:literal; )* }
        unary { $( $N:ident = $ucode:literal, $uname:literal, $um:ident, $upt:path, $uiv:path, $ud:ident, [$($uu:literal),*], $udoc:literal; )* }
        unary_k { $( $K:ident ($KT:ty) = $kcode:literal, $kname:literal, $km:ident, $kpt:path, $kiv:path, $kd:ident, $ksample:literal; )* }
    ) => {
        /// One SSA instruction. Operand fields are indices of earlier ops.
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub enum Op {
            $( $L $(($LP))?, )*
            $( $B(u32, u32), )*
            $( $N(u32), )*
            $( $K(u32, $KT), )*
        }

        /// `(name, code, arity)` of every op: the wire format between the Python tracer and the
        /// tape. Arity-0 ops read `a` as an index (`x`, `u`, `w`, `param`) or `c` as a value
        /// (`const`); `unary_k` ops (`powi`, `powf`) read their constant from `c`.
        pub const OPCODES: &[(&str, u8, u8)] = &[
            $( ($lname, $lcode, 0), )*
            $( ($bname, $bcode, 2), )*
            $( ($uname, $ucode, 1), )*
            $( ($kname, $kcode, 1), )*
        ];

        /// Every op's [`OpInfo`], in [`OPCODES`] order.
        pub const OP_INFO: &[OpInfo] = &[
            $( OpInfo { name: $lname, code: $lcode, arity: 0, ufuncs: &[], commutative: false, doc: "" }, )*
            $( OpInfo { name: $bname, code: $bcode, arity: 2, ufuncs: &[$($bu),*], commutative: $bcomm, doc: $bdoc }, )*
            $( OpInfo { name: $uname, code: $ucode, arity: 1, ufuncs: &[$($uu),*], commutative: false, doc: $udoc }, )*
            $( OpInfo { name: $kname, code: $kcode, arity: 1, ufuncs: &[], commutative: false, doc: "" }, )*
        ];

        impl Op {
            /// Decode one op from the wire format (see [`OPCODES`]); `None` for an unknown code or
            /// a constant its op cannot carry.
            pub fn from_code(code: u8, a: u32, b: u32, c: f64) -> Option<Op> {
                Some(match code {
                    0 => Op::Const(c),
                    1 => Op::Param(a),
                    2 => Op::X(a),
                    3 => Op::U(a),
                    4 => Op::W(a),
                    5 => Op::T,
                    $( $bcode => Op::$B(a, b), )*
                    $( $ucode => Op::$N(a), )*
                    $( $kcode => Op::$K(a, <$KT as WireConst>::from_wire(c)?), )*
                    _ => return None,
                })
            }

            /// The wire code of this op.
            #[inline]
            pub fn code(&self) -> u8 {
                match self {
                    $( Op::$L { .. } => $lcode, )*
                    $( Op::$B(..) => $bcode, )*
                    $( Op::$N(..) => $ucode, )*
                    $( Op::$K(..) => $kcode, )*
                }
            }

            /// The op's name in [`OPCODES`].
            pub fn name(&self) -> &'static str {
                match self {
                    $( Op::$L { .. } => $lname, )*
                    $( Op::$B(..) => $bname, )*
                    $( Op::$N(..) => $uname, )*
                    $( Op::$K(..) => $kname, )*
                }
            }

            /// Operands that are earlier ops.
            #[inline]
            pub fn args(&self) -> ([u32; 2], usize) {
                match *self {
                    $( Op::$L { .. } => ([0, 0], 0), )*
                    $( Op::$B(a, b) => ([a, b], 2), )*
                    $( Op::$N(a) => ([a, 0], 1), )*
                    $( Op::$K(a, _) => ([a, 0], 1), )*
                }
            }

            /// Is this op a leaf (no operands)?
            #[inline]
            pub fn is_leaf(&self) -> bool {
                self.args().1 == 0
            }

            /// The same op reading other operands (`b` is ignored by unary ops); leaves unchanged.
            pub fn with_args(self, a: u32, b: u32) -> Op {
                match self {
                    $( Op::$B(..) => Op::$B(a, b), )*
                    $( Op::$N(_) => Op::$N(a), )*
                    $( Op::$K(_, k) => Op::$K(a, k), )*
                    leaf => leaf,
                }
            }

            /// One op of every non-leaf kind, reading ops `a` and `b` (tests iterate over it).
            pub fn every_kind(a: u32, b: u32) -> Vec<Op> {
                vec![ $( Op::$B(a, b), )* $( Op::$N(a), )* $( Op::$K(a, $ksample), )* ]
            }
        }

        /// A number type the tape evaluates on: `f64` for points (the true system), [`Interval`]
        /// for boxes (the embedding), [`FacePair`] for both faces of a coordinate at once.
        pub trait TapeValue: Copy {
            fn constant(c: f64) -> Self;
            $( fn $bm(self, o: Self) -> Self; )*
            $( fn $um(self) -> Self; )*
            $( fn $km(self, k: $KT) -> Self; )*
        }

        impl TapeValue for f64 {
            #[inline(always)]
            fn constant(c: f64) -> Self { c }
            $( #[inline(always)] fn $bm(self, o: Self) -> Self { $bpt(self, o) } )*
            $( #[inline(always)] fn $um(self) -> Self { $upt(self) } )*
            $( #[inline(always)] fn $km(self, k: $KT) -> Self { $kpt(self, k) } )*
        }

        impl TapeValue for Interval {
            #[inline(always)]
            fn constant(c: f64) -> Self { Interval::point(c) }
            $( #[inline(always)] fn $bm(self, o: Self) -> Self { $biv(self, o) } )*
            $( #[inline(always)] fn $um(self) -> Self { $uiv(self) } )*
            $( #[inline(always)] fn $km(self, k: $KT) -> Self { $kiv(self, k) } )*
        }

        impl TapeValue for FacePair {
            #[inline(always)]
            fn constant(c: f64) -> Self { FacePair(Interval::point(c), Interval::point(c)) }
            $( #[inline(always)] fn $bm(self, o: Self) -> Self { FacePair($biv(self.0, o.0), $biv(self.1, o.1)) } )*
            $( #[inline(always)] fn $um(self) -> Self { FacePair($uiv(self.0), $uiv(self.1)) } )*
            $( #[inline(always)] fn $km(self, k: $KT) -> Self { FacePair($kiv(self.0, k), $kiv(self.1, k)) } )*
        }

        /// Forward mode: a value and its derivative along one direction, through every op's
        /// derivative rule (`deriv::rules`); over `f64` for points, over [`Interval`] for boxes.
        impl<T: Tangent> TapeValue for Dual<T> {
            #[inline(always)]
            fn constant(c: f64) -> Self { Dual { v: T::constant(c), d: T::constant(0.0) } }
            $( #[inline(always)] fn $bm(self, o: Self) -> Self { rules::$bd(self, o) } )*
            $( #[inline(always)] fn $um(self) -> Self { rules::$ud(self) } )*
            $( #[inline(always)] fn $km(self, k: $KT) -> Self { rules::$kd(self, k) } )*
        }

        /// The value of a non-leaf op from its operand values (`b` is ignored by unary ops).
        #[inline(always)]
        pub fn apply<V: TapeValue>(op: Op, a: V, b: V) -> V {
            match op {
                $( Op::$B(..) => a.$bm(b), )*
                $( Op::$N(_) => a.$um(), )*
                $( Op::$K(_, k) => a.$km(k), )*
                _ => unreachable!("leaves have no operands"),
            }
        }

        /// The value of `op` with its operands fetched by `g` (an index of an earlier op) and
        /// leaves answered by `leaf`: one match with the fetch inlined, the hot loop of every
        /// sweep (a leaf test followed by [`apply`] costs a second dispatch, ~10% of a tube).
        #[inline(always)]
        pub fn eval_with<V: TapeValue>(op: Op, g: impl Fn(u32) -> V, leaf: impl FnOnce(Op) -> V) -> V {
            match op {
                $( Op::$B(a, b) => g(a).$bm(g(b)), )*
                $( Op::$N(a) => g(a).$um(), )*
                $( Op::$K(a, k) => g(a).$km(k), )*
                leaf_op => leaf(leaf_op),
            }
        }
    };
}

op_table!(define_ops);

/// The values of one op on the lower and the upper face of a coordinate: evaluating a face
/// program on pairs dispatches once per op for both faces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacePair(pub Interval, pub Interval);

/// The info of the op named `name` (its [`OPCODES`] name).
pub fn info_by_name(name: &str) -> Option<&'static OpInfo> {
    OP_INFO.iter().find(|i| i.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_and_names_are_unique_and_round_trip() {
        for (i, a) in OP_INFO.iter().enumerate() {
            for b in &OP_INFO[i + 1..] {
                assert!(a.code != b.code && a.name != b.name, "{} / {}", a.name, b.name);
            }
        }
        for op in Op::every_kind(0, 1) {
            let info = info_by_name(op.name()).unwrap();
            assert_eq!((info.code, info.arity as usize), (op.code(), op.args().1));
            let c = match op {
                Op::PowI(_, k) => k as f64,
                Op::PowF(_, k) => k,
                _ => 0.0,
            };
            assert_eq!(Op::from_code(op.code(), 0, 1, c), Some(op));
            assert_eq!(op.with_args(0, 1), op);
        }
        assert_eq!(Op::from_code(22, 0, 0, 0.5), None, "powi needs an integer exponent");
        assert_eq!(Op::from_code(200, 0, 0, 0.0), None);
    }

    #[test]
    fn point_interval_and_pair_rules_agree() {
        // every op: the interval rule on a point contains the point rule, and the pair rule is the
        // interval rule on each face
        let (a, b) = (0.37, 1.9);
        for op in Op::every_kind(0, 1) {
            let p = apply(op, a, b);
            let i = apply(op, Interval::point(a), Interval::point(b));
            assert!(i.lo <= p && p <= i.hi, "{op:?}: {p} not in {i:?}");
            let x = Interval { lo: 0.2, hi: 0.5 };
            let y = Interval { lo: 1.5, hi: 2.0 };
            let pair = apply(op, FacePair(x, y), FacePair(y, x));
            assert_eq!(pair, FacePair(apply(op, x, y), apply(op, y, x)), "{op:?}");
        }
    }
}
