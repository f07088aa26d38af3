"""The thesis's case studies as functions that return their numbers and write their figures.

``python -m reachbox list`` lists them; ``python -m reachbox study NAME --out DIR`` runs one.
"""

from __future__ import annotations

from typing import Callable

from .equilibrium import equilibrium_sequence_study
from .multirotor import multirotor_explore_study
from .vehicle import vehicle_reach_study

__all__ = ["STUDIES", "equilibrium_sequence_study", "multirotor_explore_study", "vehicle_reach_study"]

#: name -> (function(out_dir) -> dict of numbers, one-line description)
STUDIES: dict[str, tuple[Callable[..., dict], str]] = {
    "vehicle-reach": (vehicle_reach_study, "ch. 2.6.1: vehicle reachable set with a GP-learned input disturbance"),
    "equilibrium-sequence": (equilibrium_sequence_study, "ch. 2.6.2: Theorem 4 / Proposition 1 equilibrium sequences"),
    "multirotor-explore": (multirotor_explore_study, "ch. 2.6.3: multirotor exploring a wind field in invariant safety sets"),
}
