"""Tube MPC solve times (reachbox.mpc.TubeMPC, SLSQP with exact sensitivities): the icy-road
setting (bicycle, 4 moves of 7 RK4 steps of 0.05 / 7 s) at 10 m/s with an obstacle ahead, from 20
perturbed initial boxes: `python benches/mpc_bench.py [TOL]` (TOL: SLSQP's ftol). Prints median / worst solve time, iterations
and tube / sensitivity evaluations per solve."""

import sys
import time

import numpy as np

import reachbox as rb
from reachbox.models import bicycle
from reachbox.mpc import Avoid, GoalDistance, StayIn, TubeMPC

bike = bicycle()
w = rb.ConstantBounds([-0.3], [0.3])
mpc = TubeMPC(bike, w, 0.05 / 7, 7, 4, ([-600.0, -np.pi / 3], [600.0, np.pi / 3]),
              [Avoid([0.8, -0.5], [2.0, 0.5], dims=[0, 1]), StayIn([-5, -5], [10, 5], dims=[0, 1])],
              GoalDistance([6.0, 0.0], dims=[0, 1]), tol=float(sys.argv[1]) if len(sys.argv) > 1 else 1e-6)
rng = np.random.default_rng(0)
times, its, sens, feas = [], [], [], 0
mpc.solve(rb.Box.from_center([-0.5, 0.0, 0.0, 10.0], [0.02, 0.02, 0.005, 0.05]))  # warm up
for k in range(20):
    c = np.array([-0.5, 0.0, 0.0, 10.0]) + rng.normal(0, [0.05, 0.05, 0.01, 0.3])
    t = time.perf_counter()
    r = mpc.solve(rb.Box.from_center(c, [0.02, 0.02, 0.005, 0.05]))
    times.append(time.perf_counter() - t)
    its.append(r.iterations)
    sens.append(r.sensitivity_evaluations + r.tube_evaluations)
    feas += r.feasible
t = np.array(times) * 1e3
print(f"20 solves: median {np.median(t):.1f} ms, worst {t.max():.1f} ms; iterations median {int(np.median(its))}, "
      f"tube + sensitivity evaluations median {int(np.median(sens))}; feasible (re-verified) {feas}/20")
