"""Safe-learning tube MPC (thesis ch. 3): :class:`TubeMPC` over a sound tube with exact
sensitivities, constraints over the tube's boxes, and costs over the box centres.

Every plan a solver returns is re-verified on a fresh tube with the exact (non-smooth) margins
and zero tolerance before it is called feasible.
"""

from .constraints import Avoid, Constraint, FinalIn, FinalInAny, StayIn
from .costs import CallableCost, CenterStd, CenterSum, Cost, GoalDistance
from .problem import MPCResult, TubeMPC
from .optimistic import ForceL1, OptimisticMPC, OptimisticResult, coverage
from .quantile import QuantileMPC, QuantileResult
from .safe_learning import SAFETY, Decision, SafeLearningController, apply_move, run_closed_loop

__all__ = ["TubeMPC", "MPCResult", "Constraint", "Avoid", "FinalIn", "FinalInAny", "StayIn", "Cost", "GoalDistance",
           "CenterSum", "CenterStd", "CallableCost", "SafeLearningController", "Decision", "SAFETY", "apply_move",
           "run_closed_loop", "QuantileMPC", "QuantileResult", "OptimisticMPC", "OptimisticResult", "ForceL1", "coverage"]
