"""Matplotlib drawings of boxes, tubes and trajectories in two chosen coordinates."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .box import Box
from .system import Tube

__all__ = ["draw_box", "draw_tube", "draw_trajectories", "draw_tube_over_time", "draw_regions", "draw_gp",
           "save_figure"]


def save_figure(fig: Any, out: Any, name: str, dpi: int = 110) -> str:
    """Lay out, write ``out/name`` (creating ``out``), close the figure, say where it went."""
    import pathlib

    import matplotlib.pyplot as plt

    path = pathlib.Path(out) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    print(f"   figure: {path}")
    return str(path)


def draw_box(ax: Any, box: Box | tuple[ArrayLike, ArrayLike], dims: Sequence[int] = (0, 1), **style: Any) -> Any:
    """Draw the projection of a box on coordinates ``dims`` as a rectangle."""
    from matplotlib.patches import Rectangle

    lo, hi = (box.lower, box.upper) if isinstance(box, Box) else (np.asarray(box[0]), np.asarray(box[1]))
    i, j = dims
    kw = dict(fill=False, lw=1.0)
    kw.update(style)
    return ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], **kw))


def draw_tube(ax: Any, tube: Tube, dims: Sequence[int] = (0, 1), every: int = 1, inner: bool = True,
              color: str = "tab:blue", alpha: float = 0.25, label: str | None = "tube", **style: Any) -> None:
    """Draw every ``every``-th box of a tube (and the boxes between samples with ``inner``)."""
    times, lo, hi = tube.dense() if inner else (tube.times, tube.lower, tube.upper)
    per = (lo.shape[0] - 1) // max(tube.steps, 1) if tube.steps else 1
    for k in range(0, lo.shape[0], max(1, every * per if inner else every)):
        draw_box(ax, (lo[k], hi[k]), dims, edgecolor=color, alpha=alpha, label=label if k == 0 else None, **style)
    draw_box(ax, (tube.lower[-1], tube.upper[-1]), dims, edgecolor=color, lw=2.0, label=None)
    ax.autoscale_view()


def draw_trajectories(ax: Any, trajectories: ArrayLike, dims: Sequence[int] = (0, 1), color: str = "k",
                      alpha: float = 0.3, lw: float = 0.6, label: str | None = "true trajectories") -> None:
    """Draw sampled trajectories (shape (B, T, n)) in coordinates ``dims``."""
    tr = np.asarray(trajectories)
    i, j = dims
    for b in range(tr.shape[0]):
        ax.plot(tr[b, :, i], tr[b, :, j], color=color, alpha=alpha, lw=lw, label=label if b == 0 else None)


def draw_tube_over_time(ax: Any, tube: Tube, dim: int, color: str = "tab:blue", label: str | None = "tube",
                        trajectories: ArrayLike | None = None) -> None:
    """Lower and upper bound of one coordinate over time, with optional sampled trajectories."""
    times, lo, hi = tube.dense()
    ax.fill_between(times, lo[:, dim], hi[:, dim], color=color, alpha=0.25, label=label)
    if trajectories is not None:
        tr = np.asarray(trajectories)
        for b in range(tr.shape[0]):
            ax.plot(tube.times, tr[b, :, dim], color="k", alpha=0.3, lw=0.6,
                    label="true trajectories" if b == 0 else None)
    ax.set_xlabel("t [s]")


def draw_regions(ax: Any, boxes: Sequence[Box], dims: Sequence[int] = (0, 1), kind: str = "obstacle",
                 label: str | None = None) -> None:
    """Filled boxes: ``kind`` "obstacle" (red hatched), "goal" (green) or "safe" (blue)."""
    style = {"obstacle": dict(facecolor="tab:red", alpha=0.25, hatch="//", edgecolor="tab:red"),
             "goal": dict(facecolor="tab:green", alpha=0.2, edgecolor="tab:green"),
             "safe": dict(facecolor="tab:blue", alpha=0.1, edgecolor="tab:blue")}.get(kind)
    if style is None:
        raise ValueError(f"kind must be 'obstacle', 'goal' or 'safe', got {kind!r}")
    for k, b in enumerate(boxes):
        draw_box(ax, b, dims, fill=True, label=(label or kind) if k == 0 else None, **style)


def draw_gp(ax: Any, gp: Any, grid: ArrayLike, sqrt_beta: float = 3.0, truth: Any = None,
            t: float | None = None) -> None:
    """A 1-D GP: mean, ``mu +- sqrt_beta sigma`` band, observations, and optionally the true function."""
    x = np.asarray(grid, dtype=np.float64)
    mu, sd = gp.predict(x[:, None], t=t)
    ax.fill_between(x, mu - sqrt_beta * sd, mu + sqrt_beta * sd, alpha=0.3,
                    label=f"$\\mu \\pm {sqrt_beta:g}\\sigma$")
    ax.plot(x, mu, label="GP mean")
    if truth is not None:
        ax.plot(x, truth(x), "k--", label="true function")
    if gp.n_observations:
        ax.plot(gp.X[:, 0], gp.y, "ko", ms=4, label="observations")
