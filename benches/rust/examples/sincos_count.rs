//! One interval op in a loop, for instruction counts per op (callgrind):
//! `valgrind --tool=callgrind target/release/examples/sincos_count 100000 [none|sincos|mul|add]`
//! (`none` is the loop alone, to subtract).
use reachbox_core::Interval;
fn main() {
    let reps: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(100000);
    let mode = std::env::args().nth(2).unwrap_or_default();
    let mut acc = 0.0;
    for i in 0..reps {
        let c = (i % 1000) as f64 * 1e-4 - 0.05;
        let x = Interval { lo: c - 0.05, hi: c + 0.05 };
        let x = std::hint::black_box(x);
        match mode.as_str() {
            "none" => acc += x.lo + x.hi,
            "mul" => { let y = x.mul(std::hint::black_box(Interval::point(9.8))); acc += y.lo + y.hi }
            "add" => { let y = x.add(std::hint::black_box(Interval::point(9.8))); acc += y.lo + y.hi }
            _ => { let (s, c) = x.sin_cos(); acc += s.lo + c.hi }
        }
    }
    println!("{acc}");
}
