r"""Heun's predictor-corrector on the crack path: a smaller path error per increment.

An explicit step turns the tip by the kink angle :math:`\theta_0` of the criterion at the
current tip and grows a straight segment: the path is Euler's polygon of the direction field
of the criterion, with a path error of order :math:`\Delta a` (the segment follows the
tangent at its start, while a curving path turns by :math:`\kappa\,\Delta a` along it). The
corrector solves once more with the predicted segment, reads the kink :math:`\theta_1` the
criterion asks for at the predicted tip, and grows the segment along the mean of the two
directions instead,

.. math::
    \theta = \theta_0 + \tfrac12\,\theta_1,

the trapezoidal (Heun) rule, whose path error is of order :math:`\Delta a^2` for a smooth
direction field. A crack's is not smooth (each step is a kink, and the criterion at the new tip
sees it): on the slightly inclined edge crack (``tests/test_growth.py``,
``test_path_converges_when_the_increment_is_halved``) both schemes converge about linearly in
:math:`\Delta a` (successive paths 1.9x and 1.6x closer per halving on n = 81), the corrected
paths 2.3-2.6x closer to each other than the explicit ones. It is what the local symmetry
criterion (:mod:`~.symmetry`) does implicitly: there the trial solves choose the chord whose end
has :math:`K_{II} = 0`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .advance import advance_tips
from .criteria import kink_angle

if TYPE_CHECKING:
    from .driver import CrackGrowth

__all__ = ["corrected_kinks"]


def corrected_kinks(sim: CrackGrowth, active: dict, theta: dict, da: dict, timings: dict) -> int:
    r"""Correct the kinks ``theta`` (in place) by one predictor solve; returns 1 (0 if skipped).

    A tip whose predicted segment stops (a boundary, a hole, another crack) keeps its
    predicted kink, and so do all tips when the predictor solve or its SIFs fail (a predicted
    tip too close to a boundary for its SIF disc).
    """
    trial, res = advance_tips(sim.msh, sim.cracks, active, theta, da)
    try:
        _, Kt, tt, _ = sim.solve(trial)
    except (ValueError, RuntimeError):
        return 0
    for p in timings:
        timings[p] += tt[p]
    for key in active:
        r = Kt.get(key)
        if r is None or res[key][1] != "growing":
            continue
        theta[key] += 0.5 * kink_angle(r["K_I"], r["K_II"], sim.criterion)
    return 1
