"""The thesis's case studies as functions that return their numbers and write their figures.

``python -m reachbox list`` lists them; ``python -m reachbox study NAME --out DIR`` runs one
(:func:`run`): it prints its table, writes its figures and writes every number it returns
(values, timings, escape counts, pass / fail checks) to ``DIR/NAME.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from typing import Any, Callable

import numpy as np

from ..box import Box

from .asif_landing import asif_landing_study
from .equilibrium import equilibrium_sequence_study
from .icy_road import mpc_icy_road_study
from .mixed_jacobian import mixed_jacobian_example_study
from .multirotor import multirotor_explore_study
from .boat import mpc_boat_study
from .multirotor_mpc import mpc_multirotor_study
from .quantile import quantile_mpc_study, quantile_oneshot_study
from .optimistic import optimistic_mpc_study
from .rta_landing import rta_landing_study
from .rta_tv_landing import rta_tv_landing_study
from .vehicle import vehicle_reach_study

__all__ = ["STUDIES", "run", "to_json", "asif_landing_study", "equilibrium_sequence_study", "mixed_jacobian_example_study", "mpc_icy_road_study", "mpc_boat_study", "mpc_multirotor_study",
           "multirotor_explore_study", "optimistic_mpc_study", "quantile_mpc_study", "quantile_oneshot_study", "rta_landing_study", "rta_tv_landing_study",
           "vehicle_reach_study"]

#: name -> (function(out_dir) -> dict of numbers, one-line description)
STUDIES: dict[str, tuple[Callable[..., dict], str]] = {
    "vehicle-reach": (vehicle_reach_study, "ch. 2.6.1: vehicle reachable set with a GP-learned input disturbance"),
    "equilibrium-sequence": (equilibrium_sequence_study, "ch. 2.6.2: Theorem 4 / Proposition 1 equilibrium sequences"),
    "multirotor-explore": (multirotor_explore_study, "ch. 2.6.3: multirotor exploring a wind field in invariant safety sets"),
    "mixed-jacobian-example": (mixed_jacobian_example_study,
                               "ch. 7.5.1: mixed-Jacobian tubes with and without the first-order disturbance interaction"),
    "mpc-icy-road": (mpc_icy_road_study, "ch. 3.4.1: Algorithm 1, safe-learning tube MPC on the icy road (20 seeds)"),
    "mpc-boat": (mpc_boat_study, "ch. 3.4.3: Algorithm 1, safe-learning tube MPC for a boat crossing a river (20 seeds)"),
    "mpc-multirotor": (mpc_multirotor_study,
                       "ch. 3.4.2: Algorithm 1, safe-learning tube MPC on the planar multirotor in a wind field (20 seeds)"),
    "optimistic-mpc": (optimistic_mpc_study,
                       "ch. 4.5: Table 4.1, pessimistic vs optimistic cost-aware MPC over seeded winds (Algorithms 2-3)"),
    "quantile-oneshot": (quantile_oneshot_study,
                         "ch. 5.5.1: Table 5.1, one-shot multi-quantile plans (Full / Conservative / Reckless), 1000 true runs"),
    "quantile-mpc": (quantile_mpc_study,
                     "ch. 5.5.2: Table 5.2, multi-quantile MPC in closed loop (Full / Conservative / Reckless), 10 frictions"),
    "rta-landing": (rta_landing_study, "ch. 6.4: Algorithm 4, runtime-assured multirotor landing in a learned wind (20 seeds)"),
    "rta-tv-landing": (rta_tv_landing_study,
                       "ch. 7.5.2: Algorithm 5, eq. 7.41 tubes and a time-varying GP, landing in a changing wind (20 seeds)"),
    "asif-landing": (asif_landing_study,
                     "ch. 7.5.3: implicit ASIF, an uncertified landing controller kept inside the safety set (20 seeds)"),
}


def to_json(v: Any) -> Any:
    """The data of a study's result as JSON values: numbers, strings, booleans, lists and dicts;
    a :class:`Box` as ``{"lower": [...], "upper": [...]}``, arrays as nested lists, dataclasses
    field by field, non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"``. Objects that
    are not data (systems, GP models, bound tables) are left out: ``None`` marks them."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        x = float(v)
        return x if math.isfinite(x) else ("nan" if math.isnan(x) else ("inf" if x > 0 else "-inf"))
    if isinstance(v, (str, pathlib.Path)):
        return str(v)
    if v is None:
        return None
    if isinstance(v, Box):
        return {"lower": to_json(v.lower), "upper": to_json(v.upper)}
    if isinstance(v, np.ndarray):
        return [to_json(x) for x in v.tolist()] if v.ndim else to_json(v.item())
    if isinstance(v, dict):
        out = {str(k): to_json(x) for k, x in v.items()}
        return {k: x for k, x in out.items() if x is not _SKIP}
    if isinstance(v, (list, tuple)):
        return [x for x in (to_json(x) for x in v) if x is not _SKIP]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_json({f.name: getattr(v, f.name) for f in dataclasses.fields(v)})
    return _SKIP


_SKIP = object()


def run(name: str, out: str | pathlib.Path = "out", **options: Any) -> dict:
    """Run study ``name`` (printing its table, writing its figures into ``out``) and write its
    numbers to ``out/NAME.json``; returns the study's result. ``options`` (e.g. ``trials``,
    ``executor``) go to the studies that take them."""
    if name not in STUDIES:
        raise ValueError(f"unknown study {name!r}: expected one of {', '.join(sorted(STUDIES))}")
    fn = STUDIES[name][0]
    import inspect
    takes = inspect.signature(fn).parameters
    for k in options:
        if k not in takes:
            raise ValueError(f"study {name!r} has no option {k!r} (it takes: "
                             f"{', '.join(p for p in takes if p not in ('out', 'plot')) or 'none'})")
    res = fn(out, **options)
    path = pathlib.Path(out)
    path.mkdir(parents=True, exist_ok=True)
    doc = {"study": name, "description": STUDIES[name][1], "results": to_json(res)}
    (path / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
    return res
