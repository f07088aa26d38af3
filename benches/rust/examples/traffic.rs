use reachbox_bench::traffic;
use reachbox_core::integrate::{reach, Inputs, Method, ReachSpec, Record};
use reachbox_core::{Bounds, DisturbanceMode, Embedding, Interval};
fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(100);
    let tape = traffic(n);
    let b = Bounds::constant(&[Interval { lo: 20.0, hi: 30.0 }]);
    let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
    let lo: Vec<f64> = (0..n).map(|i| 50.0 + (i % 7) as f64).collect();
    let hi: Vec<f64> = lo.iter().map(|v| v + 5.0).collect();
    let spec = ReachSpec { dt: 0.01, steps: 1000, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
    let t = std::time::Instant::now();
    let mut acc = 0.0;
    for _ in 0..std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(20) { acc += reach(&emb, &lo, &hi, &Inputs::constant(&[], &[]), &spec).unwrap().upper[5]; }
    let reps: f64 = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(20.0);
    println!("n={n} {:.2} ms per 1000-step tube ({acc})", t.elapsed().as_secs_f64() * 1e3 / reps);
    println!("tape ops {}", tape.len());
}
