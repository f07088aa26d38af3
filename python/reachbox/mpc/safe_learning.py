"""Algorithm 1 (thesis ch. 3): the safe-learning control scheme over two tube MPCs and a safety
controller, with Theorem 8's fallback.

At every control step: if a goal plan was certified earlier, run it to its end. Otherwise try the
goal problem; if its plan is feasible (re-verified on a fresh tube), keep it and run it to the end.
Else try the safe / explore problem (a plan that ends in the safe set); if feasible, it becomes the
stored plan. Else keep the unexecuted rest of the stored plan followed by the safety controller.
The first entry of the stored plan is applied. The stored plan therefore always either ends in the
safe set or hands over to the safety controller there (Theorem 8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..box import Box
from ..system import Tube
from .problem import MPCResult, TubeMPC
from .._blas import one_blas_thread

F64 = NDArray[np.float64]

__all__ = ["SafeLearningController", "Decision", "SAFETY", "apply_move", "run_closed_loop"]

#: A plan entry meaning "apply the safety controller for this move".
SAFETY = None

MODES = ("goal", "goal-plan", "explore", "fallback")


@dataclass
class Decision:
    """What to apply for the next move: ``u`` (m,) held over the move, or ``u is None`` and the
    safety controller ``law(x)`` applied as feedback. ``mode`` is ``"goal"`` (a goal plan was
    just certified), ``"goal-plan"`` (running it), ``"explore"`` (a safe plan was just certified)
    or ``"fallback"`` (neither: the stored plan's rest, then the safety controller). ``tube`` is
    the certified tube of the plan being run and ``move`` the index of this move in it (None when
    the safety controller acts, which has no tube)."""
    mode: str
    u: F64 | None
    law: Callable[[F64], F64] | None
    tube: Tube | None
    move: int | None
    solve_time: float
    results: dict = field(default_factory=dict)


class SafeLearningController:
    """Algorithm 1 over ``goal_mpc`` and ``safe_mpc`` (:class:`TubeMPC` with the same system,
    move length and input bounds) and ``safety_controller(x) -> u`` (a Python feedback law; its
    inputs are checked against the input bounds at every use).

    Use ``decision = ctrl.step(box)`` once per move with the box of the current state (a point box
    for a measured state), apply it to the plant, update the bounds (``ctrl.set_bounds(w)``)."""

    def __init__(self, goal_mpc: TubeMPC, safe_mpc: TubeMPC, safety_controller: Callable[[F64], ArrayLike]) -> None:
        for name, mp in (("goal_mpc", goal_mpc), ("safe_mpc", safe_mpc)):
            if not isinstance(mp, TubeMPC):
                raise TypeError(f"{name} must be a reachbox.mpc.TubeMPC, got {type(mp).__name__}")
        if goal_mpc.system is not safe_mpc.system or goal_mpc.spm != safe_mpc.spm or goal_mpc.dt != safe_mpc.dt:
            raise ValueError("goal_mpc and safe_mpc must share the system, dt and steps_per_move")
        if not (np.array_equal(goal_mpc.u_lower, safe_mpc.u_lower) and np.array_equal(goal_mpc.u_upper, safe_mpc.u_upper)):
            raise ValueError("goal_mpc and safe_mpc must share the input bounds")
        if not callable(safety_controller):
            raise TypeError("safety_controller must be callable, x -> u")
        self.goal_mpc, self.safe_mpc, self._law = goal_mpc, safe_mpc, safety_controller
        self.plan: list = [SAFETY]  # Pi_0: the safety controller
        self.tube: Tube | None = None
        self.move = 0  # index of the plan's next entry in its tube
        self.goal_reached_plan = False
        self.log: list[Decision] = []

    @property
    def m(self) -> int:
        return self.goal_mpc.system.m

    def safety(self, x: ArrayLike) -> F64:
        """The safety controller's input at ``x``, checked against the input bounds."""
        u = np.asarray(self._law(np.asarray(x, dtype=np.float64)), dtype=np.float64)
        if u.shape != (self.m,) or not np.isfinite(u).all():
            raise ValueError(f"safety_controller must return a finite input of shape ({self.m},), got {u!r}")
        lo, hi = self.goal_mpc.u_lower, self.goal_mpc.u_upper
        if (u < lo).any() or (u > hi).any():
            raise ValueError(f"safety_controller returned u = {u.tolist()} outside the input bounds "
                             f"[{lo.tolist()}, {hi.tolist()}]")
        return u

    def set_bounds(self, w: Any) -> None:
        """New disturbance bounds (e.g. GP tables after an observation) for both problems."""
        self.goal_mpc.w = w
        self.safe_mpc.w = w

    def _warm(self, mpc: TubeMPC) -> F64 | None:
        # the stored plan shifted by one move, padded with its last move
        moves = [u for u in self.plan[1:] if u is not None]
        if not moves:
            return None
        rows = (moves + [moves[-1]] * mpc.moves)[: mpc.moves]
        return np.array(rows)

    @one_blas_thread
    def step(self, box: Box) -> Decision:
        """Decide the next move from the box of the current state (and shift the stored plan)."""
        t0 = time.perf_counter()
        results: dict[str, MPCResult] = {}
        if self.goal_reached_plan and self.plan and self.plan[0] is not None:
            mode = "goal-plan"
        else:
            self.goal_reached_plan = False
            mode = None
            r = self.goal_mpc.solve(box, warm_start=self._warm(self.goal_mpc))
            results["goal"] = r
            if r.feasible:
                mode, self.plan, self.tube, self.move, self.goal_reached_plan = "goal", list(r.u), r.tube, 0, True
            else:
                r = self.safe_mpc.solve(box, warm_start=self._warm(self.safe_mpc))
                results["explore"] = r
                if r.feasible:
                    mode, self.plan, self.tube, self.move = "explore", list(r.u), r.tube, 0
                else:
                    mode = "fallback"
        if not self.plan:
            self.plan = [SAFETY]
        entry = self.plan[0]
        if entry is None:
            d = Decision(mode, None, self.safety, None, None, time.perf_counter() - t0, results)
        else:
            d = Decision(mode, np.array(entry), None, self.tube, self.move, time.perf_counter() - t0, results)
        # shift: the rest of the plan, then the safety controller (Algorithm 1's append)
        self.plan = self.plan[1:] + ([SAFETY] if not self.goal_reached_plan or len(self.plan) == 1 else [])
        if entry is not None:
            self.move += 1
        else:
            self.tube = None
        self.log.append(d)
        return d


def apply_move(plant: Any, x: ArrayLike, decision: Decision, *, dt: float, steps: int, t0: float = 0.0,
               w: Callable[[float, F64], ArrayLike] | None = None, fine: int = 4) -> F64:
    """Apply one decision to the true plant: ``plant`` a :class:`reachbox.System` of the true
    dynamics, from the state ``x`` over ``steps`` integration steps of ``dt`` (one move), RK4 with
    ``fine`` steps per ``dt``. A move is held constant; the safety controller is applied as
    feedback, recomputed every fine step. ``w(t, x)`` gives the true disturbance values (held over
    each fine step) when the plant has disturbances. Returns the states at the integration steps
    (steps + 1, n)."""
    x = np.asarray(x, dtype=np.float64)
    h = dt / fine
    out = [x]
    t = t0
    for _ in range(steps):
        for _ in range(fine):
            u = decision.u if decision.u is not None else decision.law(x)
            wv = None if w is None else np.asarray(w(t, x), dtype=np.float64)
            x = plant.simulate(x, u=u, w=wv, dt=h, steps=1, substeps=1)[-1]
            t += h
        out.append(x)
    return np.array(out)


def run_closed_loop(ctrl: SafeLearningController, plant: Any, x0: ArrayLike, *, max_steps: int,
                    observe: Callable[[F64], Any], unsafe: list, goal: tuple[ArrayLike, ArrayLike],
                    goal_center: ArrayLike, goal_dims: list[int], fine: int = 4,
                    w: Callable[[float, F64], ArrayLike] | None = None, verbose: bool = False) -> dict:
    """Algorithm 1 against the true ``plant`` (a :class:`reachbox.System`) from ``x0``: per move
    ``ctrl.step`` on the point box of the true state, :func:`apply_move`, then ``observe(x)``
    (take an observation at the new state and return the updated bounds, given to the
    controller). Counts, on every integration step of the true trajectory, the states inside an
    unsafe box (``unsafe``: ``(lower, upper, dims)``) and those outside the certified tube of the
    move being run; stops when a goal plan has run to its end inside ``goal``. Returns the per-step
    log and the counts."""
    mp = ctrl.goal_mpc
    spm, dt, ts = mp.spm, mp.dt, mp.spm * mp.dt
    x = np.asarray(x0, dtype=np.float64).copy()
    glo, ghi = (np.asarray(v, dtype=np.float64) for v in goal)
    gc, gd = np.asarray(goal_center, dtype=np.float64), list(goal_dims)
    traj, steps, n_unsafe, outside, reached, plans = [x.copy()], [], 0, 0, None, []
    for k in range(max_steps):
        d = ctrl.step(Box(x, x))
        seg = apply_move(plant, x, d, dt=dt, steps=spm, t0=k * ts, w=w, fine=fine)
        if d.tube is not None:
            s = d.move * spm
            lo, hi = d.tube.lower[s:s + spm + 1], d.tube.upper[s:s + spm + 1]
            outside += int(((seg < lo - 1e-9) | (seg > hi + 1e-9)).any(axis=1).sum())
        for lo, hi, dims in unsafe:
            n_unsafe += int(((seg[:, dims] >= lo) & (seg[:, dims] <= hi)).all(axis=1).sum())
        if d.mode in ("goal", "explore"):
            plans.append((d.tube.lower, d.tube.upper))
        x = seg[-1]
        traj.extend(seg[1:])
        ctrl.set_bounds(observe(x))
        feas = {name: bool(r.feasible) for name, r in d.results.items()}
        dist = float(np.linalg.norm(x[gd] - gc))
        steps.append({"step": k, "mode": d.mode, "solve_time": d.solve_time, "feasible": feas,
                      "distance_to_goal": dist, "iterations": {nm: r.iterations for nm, r in d.results.items()},
                      "sensitivity_evaluations": sum(r.sensitivity_evaluations for r in d.results.values()),
                      "tube_evaluations": sum(r.tube_evaluations for r in d.results.values())})
        if verbose:
            print(f"  {k:3d} {d.mode:<10} {d.solve_time * 1e3:8.1f} ms  feasible {feas}  goal distance {dist:6.2f}")
        if d.mode in ("goal", "goal-plan") and ctrl.plan[0] is None and np.all(x >= glo) and np.all(x <= ghi):
            reached = k + 1
            break
    # MPC step times: the steps that solved (a goal plan's later moves solve nothing)
    times = [s["solve_time"] for s in steps if s["mode"] != "goal-plan"] or [0.0]
    return {"steps_to_goal": reached, "steps": steps, "unsafe_violations": n_unsafe, "outside_tubes": outside,
            "trajectory": np.array(traj), "median_step_time": float(np.median(times)),
            "worst_step_time": float(np.max(times)), "modes": [s["mode"] for s in steps],
            "fallback_steps": sum(s["mode"] == "fallback" for s in steps),
            "safety_controller_steps": sum(dd.u is None for dd in ctrl.log), "plans": plans}
