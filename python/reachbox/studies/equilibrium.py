"""Ch. 2.6.2: equilibrium sequences of Theorem 4 and Proposition 1 on the example of eq. 2.78."""

from __future__ import annotations

import pathlib

import numpy as np

from ..box import Box
from ..invariance import equilibrium_sequence, is_forward_invariant
from ..bounds import ConstantBounds
from ..models import equilibrium_example


def slope_bounds(m: float):
    """Eqs. 2.79-2.80: |w| <= m max(|x1_lo|, |x1_hi|)."""
    return lambda lo, hi: ([-m * max(abs(lo[0]), abs(hi[0]))], [m * max(abs(lo[0]), abs(hi[0]))])


def equilibrium_sequence_study(out: str | pathlib.Path = "out", plot: bool = True) -> dict:
    """m = 2 from [(-7, -7), (7, 7)] (Theorem 4), then m = 1 from that equilibrium (Proposition 1)."""
    sys = equilibrium_example()
    s2 = equilibrium_sequence(sys, Box([-7.0, -7.0], [7.0, 7.0]), slope_bounds(2.0))
    s1 = equilibrium_sequence(sys, s2.box, slope_bounds(1.0))
    inv2 = is_forward_invariant(sys, s2.box, ConstantBounds(*slope_bounds(2.0)(s2.box.lower, s2.box.upper)), disturbance="box")
    inv1 = is_forward_invariant(sys, s1.box, ConstantBounds(*slope_bounds(1.0)(s1.box.lower, s1.box.upper)), disturbance="box")
    res = {
        "m2_box": s2.box, "m2_iterations": len(s2.lower) - 1, "m2_ordered_from": s2.ordered_from,
        "m2_invariant": inv2.invariant,
        "m1_box": s1.box, "m1_iterations": len(s1.lower) - 1, "m1_ordered_from": s1.ordered_from,
        "m1_invariant": inv1.invariant,
    }
    print("ch. 2.6.2 equilibrium sequences (Theorem 4, Proposition 1)")
    for m, s, inv in ((2, s2, inv2), (1, s1, inv1)):
        lo, hi = s.box.lower, s.box.upper
        print(f"  m = {m}: [({lo[0]:.4f}, {lo[1]:.4f}), ({hi[0]:.4f}, {hi[1]:.4f})] after {len(s.lower) - 1} "
              f"iterations, ordered (2.26) from k = {s.ordered_from}, forward invariant (Theorem 3): {inv.invariant}")
    if plot:
        res["figures"] = _figures(s2, s1, pathlib.Path(out))
    return res


def _figures(s2, s1, out: pathlib.Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plot import draw_box, save_figure

    paths = []
    for name, seq, first, last, title in (
        ("fig_2_4_theorem4.png", s2, "tab:red", "tab:green", "Theorem 4, m = 2, from [(-7,-7),(7,7)]"),
        ("fig_2_5_proposition1.png", s1, "tab:green", "tab:blue", "Proposition 1, m = 1, from the m = 2 equilibrium"),
    ):
        fig, ax = plt.subplots(figsize=(5.5, 5))
        boxes = seq.boxes
        draw_box(ax, boxes[0], edgecolor=first, lw=2, label="initial $[x^1, \\bar x^1]$")
        for b in boxes[1:-1]:
            draw_box(ax, b, edgecolor="k", ls="--", lw=0.8)
        draw_box(ax, boxes[-1], edgecolor=last, lw=2, label="converged (forward invariant)")
        lim = 1.1 * max(float(np.max(np.abs(b.upper))) for b in boxes)
        ax.set(xlim=(-lim, lim), ylim=(-lim, lim), xlabel="$x_1$", ylabel="$x_2$", title=title)
        ax.plot([], [], "k--", lw=0.8, label="iterates $k = 2, 3, \\dots$")
        ax.legend(loc="upper left", fontsize=8)
        paths.append(save_figure(fig, out, name, dpi=120))
    return paths
