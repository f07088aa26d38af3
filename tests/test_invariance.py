"""Forward invariance (Theorems 3, 4, 6, Proposition 1) and the chapter-2 studies 2.6.1, 2.6.2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

import reachbox as rb
from reachbox.invariance import equilibrium_sequence, is_forward_invariant, largest_invariant_box
from reachbox.models import equilibrium_example
from reachbox.montecarlo import disturbance_signals
from reachbox.studies import equilibrium_sequence_study, vehicle_reach_study
from reachbox.studies.equilibrium import slope_bounds

CODE_M2 = (1.72405339857778, 3.40045286756293)  # the original code's converged values


def test_equilibrium_sequence_reproduces_2_6_2(equilibrium_system):
    e = equilibrium_system
    s2 = equilibrium_sequence(e, rb.Box([-7.0, -7.0], [7.0, 7.0]), slope_bounds(2.0))
    assert s2.converged
    np.testing.assert_allclose(s2.box.upper, CODE_M2, atol=5e-5)
    np.testing.assert_allclose(s2.box.lower, [-v for v in CODE_M2], atol=5e-5)
    assert s2.ordered_from == 2  # "At k = 2, the sequence fulfills (2.26)"
    s1 = equilibrium_sequence(e, s2.box, slope_bounds(1.0))  # Proposition 1: ordered from the start
    assert s1.converged and s1.ordered_from == 1
    np.testing.assert_allclose(s1.box.upper, [1.0, 1.0], atol=5e-5)
    np.testing.assert_allclose(s1.box.lower, [-1.0, -1.0], atol=5e-5)
    for a, b in zip(s1.boxes, s1.boxes[1:]):
        assert a.contains_box(b)


def true_system(m: float):
    """Eq. 2.78 with the disturbance w = m x1 s(t), s in [-1, 1]: |w| <= m |x1| as in eqs. 2.79-2.80."""
    def f(x, u, s, t):
        x1, x2 = x
        w = m * x1 * s[0]
        return [-x1 - x1**3 - x2 - w, -x2 - x2**3 + x1 + w**3]

    return rb.System(f, n=2, p=1)


def test_invariant_box_holds_10k_trajectories_and_a_rejected_box_is_left(equilibrium_system):
    e = equilibrium_system
    box = equilibrium_sequence(e, rb.Box([-7.0, -7.0], [7.0, 7.0]), slope_bounds(2.0)).box
    w = rb.ConstantBounds(*slope_bounds(2.0)(box.lower, box.upper))
    assert is_forward_invariant(e, box, w).invariant
    truth = true_system(2.0)
    rng = np.random.default_rng(0)
    x0 = box.sample(10_000, rng, corners=True)
    s = disturbance_signals([-1.0], [1.0], 10_000, 500, rng)
    traj = truth.simulate(x0, w=s, dt=0.01, steps=500, substeps=4)
    assert np.all(traj >= box.lower - 1e-9) and np.all(traj <= box.upper + 1e-9)
    # a 10% smaller box is rejected, and the worst-case disturbance drives a trajectory out of it
    small = rb.Box(0.9 * box.lower, 0.9 * box.upper)
    chk = is_forward_invariant(e, small, rb.ConstantBounds(*slope_bounds(2.0)(small.lower, small.upper)))
    assert not chk.invariant and (chk.failing_lower or chk.failing_upper)
    x0 = small.sample(2000, rng, corners=True)
    s = disturbance_signals([-1.0], [1.0], 2000, 300, rng)
    traj = truth.simulate(x0, w=s, dt=0.01, steps=300, substeps=4)
    assert np.any(traj < small.lower - 1e-6) or np.any(traj > small.upper + 1e-6)


def test_theorem6_never_more_conservative_than_theorem3():
    """Bounds over faces (Theorem 6) accept every box the whole-box bounds (Theorem 3) accept."""
    x = np.linspace(-4, 4, 161)
    table = rb.GridBounds([rb.GridTable("x0", x, -2 * np.abs(x), 2 * np.abs(x))])
    e = equilibrium_example()
    rng = np.random.default_rng(1)
    accepted3 = accepted6 = 0
    for _ in range(300):
        c = rng.uniform([-0.8, -0.5], [0.8, 0.5])  # off-centre: the x1 faces see different |x1|
        r = rng.uniform([1.6, 3.0], [3.0, 7.0])
        b = rb.Box(c - r, c + r)
        t3 = is_forward_invariant(e, b, table, disturbance="box").invariant
        t6 = is_forward_invariant(e, b, table, disturbance="face").invariant
        assert t6 or not t3
        accepted3 += t3
        accepted6 += t6
    assert accepted6 > accepted3


def test_largest_invariant_box_avoids_obstacles(equilibrium_system):
    e = equilibrium_system
    x = np.linspace(-6, 6, 241)
    w = rb.GridBounds([rb.GridTable("x0", x, -0.5 * np.abs(x), 0.5 * np.abs(x))])  # |w| <= |x1| / 2
    obstacle = rb.Box([2.0, -10.0], [3.0, 10.0])
    box, s = largest_invariant_box(e, [0.0, 0.0], [1.0, 1.0], w, obstacles=[obstacle], scale_max=5.0)
    assert box is not None and not box.intersects(obstacle)
    assert is_forward_invariant(e, box, w, disturbance="face").invariant
    free, s_free = largest_invariant_box(e, [0.0, 0.0], [1.0, 1.0], w, scale_max=5.0)
    assert 1.0 < s < 2.0 <= s_free  # the obstacle at x1 = 2 caps the growth


def test_equilibrium_study_numbers_and_figures(tmp_path):
    res = equilibrium_sequence_study(tmp_path)
    assert [round(v, 4) for v in res["m2_box"].upper] == [round(v, 4) for v in CODE_M2]
    assert [round(v, 4) for v in res["m1_box"].upper] == [1.0, 1.0]
    assert res["m2_invariant"] and res["m1_invariant"]
    for f in res["figures"]:
        assert (tmp_path / f.split("/")[-1]).stat().st_size > 10_000


def test_vehicle_study(tmp_path):
    """Every tube holds 10^3 true trajectories, and the final box shrinks as observations arrive."""
    res = vehicle_reach_study(tmp_path, trajectories=1000)
    assert res["escapes"] == 0
    assert res["areas_shrink"]
    areas = [u["final_area"] for u in res["updates"]]
    assert areas[-1] < 0.01 * areas[0]
    assert (tmp_path / "fig_2_3_vehicle_reach.png").stat().st_size > 20_000


def test_face_mode_never_looser_on_the_vehicle_study(bike):
    from reachbox.gp import GaussianProcess, grid_bounds
    from reachbox.studies.vehicle import DT, HALF, X0, maneuver

    gp = GaussianProcess(11.0, 45.0, 0.01).fit([[-2.0], [-10.0]], [1.6, 8.0])
    w = grid_bounds([gp], ["u0"], [np.linspace(-30, 5, 351)], sqrt_beta=3.0)
    U = maneuver(np.arange(160) * DT)
    b = rb.Box(X0 - HALF, X0 + HALF)
    face = bike.reach(b, u=U, w=w, dt=DT, steps=160, disturbance="face")
    whole = bike.reach(b, u=U, w=w, dt=DT, steps=160, disturbance="box")
    assert np.all(face.lower >= whole.lower - 1e-12) and np.all(face.upper <= whole.upper + 1e-12)


def test_cli_list_and_study(tmp_path):
    out = subprocess.run([sys.executable, "-m", "reachbox", "list"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and all(n in out.stdout for n in ("vehicle-reach", "equilibrium-sequence", "multirotor-explore"))
    out = subprocess.run([sys.executable, "-m", "reachbox", "study", "equilibrium-sequence", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "m = 2: [(-1.7241, -3.4005), (1.7241, 3.4005)]" in out.stdout
    # every printed number is in OUT/NAME.json too
    doc = json.loads((tmp_path / "equilibrium-sequence.json").read_text())
    res = doc["results"]
    assert doc["study"] == "equilibrium-sequence" and res["m2_invariant"] is True and res["m1_invariant"] is True
    assert [round(v, 4) for v in res["m2_box"]["upper"]] == [1.7241, 3.4005] and res["m2_iterations"] == 17
    assert res["m1_ordered_from"] == 1 and len(res["figures"]) == 2
    bad = subprocess.run([sys.executable, "-m", "reachbox", "study", "nope"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "invalid choice" in bad.stderr
