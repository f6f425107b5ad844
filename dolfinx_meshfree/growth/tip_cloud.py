r"""Tip-following RK particle clouds for crack growth (the hybrid of seed section 3.4).

Each step, the particles are the points of one fixed lattice of spacing :math:`h` anchored at
the origin, :math:`x_k = h k`, :math:`k \in \mathbb{Z}^2`, that lie inside the body within
``radius`` of a growing tip (:func:`~dolfinx_meshfree.sprinkle` with ``anchor=(0, 0)``: each rank
owns the particles of its own cells, and the set does not depend on the partition). A particle
that stays in a tip zone keeps its position from step to step; particles are added ahead of a
moving tip and dropped behind it. The cloud enriches the FE space hierarchically
(:class:`~dolfinx_meshfree.RKEnrichment`, seed eq. 77), made discontinuous across the cracks
by the diffraction method (:mod:`~dolfinx_meshfree.rk.diffraction`), next to the Heaviside and
crack-tip enrichments of X-FEM (seed eqs. 34, 45–47).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

import dolfinx

from ..enrichments import RKEnrichment
from ..fracture.crack import Crack
from ..rk.particles import sprinkle

__all__ = ["TIP_PARTICLE_KEYS", "check_tip_particles", "tip_cloud"]

TIP_PARTICLE_KEYS: dict[str, object] = {
    "radius": None, "spacing": None, "order": 2, "support": 3.2, "diffraction_power": 2.0}
"""Keys of ``tip_particles`` and their defaults (None: required). The support (in spacings)
is 3.2, not RKEnrichment's 2.5: a point next to a crack face sees the lattice rows of its own
side only, and order 2 needs three rows in reach (with 2.5 the cells along the faces behind the
tip have singular moment matrices and are ramped out of the cloud)."""


def check_tip_particles(settings: dict | None) -> dict | None:
    """Validate ``tip_particles`` and fill in the defaults.

    Args:
        settings: ``dict(radius, spacing, order=2, support=3.2, diffraction_power=2.0)``
            (``radius`` of the cloud around each tip, lattice ``spacing``, RK ``order``,
            ``support`` radius in spacings, the diffraction exponent), or None.

    Returns:
        The complete settings (plain floats and ints, for the checkpoint), or None.

    Raises:
        ValueError: On an unknown or missing key, or a non-positive radius, spacing or support,
            an order outside 0..3, or a radius not larger than the spacing; each message
            names the fix.
    """
    if settings is None:
        return None
    if not isinstance(settings, dict):
        raise ValueError("tip_particles must be a dict, e.g. dict(radius=1.5, spacing=0.1, "
                         f"order=2), or None; got {settings!r}")
    valid = ", ".join(TIP_PARTICLE_KEYS)
    unknown = sorted(set(settings) - set(TIP_PARTICLE_KEYS))
    if unknown:
        raise ValueError(f"unknown tip_particles key(s) {', '.join(unknown)}; the valid keys "
                         f"are {valid}")
    out = {**TIP_PARTICLE_KEYS, **settings}
    missing = [k for k, v in out.items() if v is None]
    if missing:
        raise ValueError(f"tip_particles needs {', '.join(missing)} (e.g. dict(radius=1.5, "
                         "spacing=0.1, order=2))")
    for key in ("radius", "spacing", "support"):
        val = out[key]
        if isinstance(val, bool) or not (np.isfinite(float(val)) and float(val) > 0):
            raise ValueError(f"tip_particles[{key!r}] must be a positive length, got {val!r}")
        out[key] = float(val)
    order = out["order"]
    if isinstance(order, bool) or int(order) != order or not 0 <= int(order) <= 3:
        raise ValueError(f"tip_particles['order'] must be 0, 1, 2 or 3, got {order!r}")
    out["order"] = int(order)
    lam = float(out["diffraction_power"])
    if not (np.isfinite(lam) and lam >= 1.0):
        raise ValueError(f"tip_particles['diffraction_power'] must be >= 1 (1 or 2), got {lam!r}")
    out["diffraction_power"] = lam
    if not out["radius"] > out["spacing"]:
        raise ValueError(
            f"tip_particles: the radius {out['radius']:g} must exceed the spacing "
            f"{out['spacing']:g} (the cloud needs several particles across); increase the "
            "radius or decrease the spacing")
    return out


def tip_cloud(
    msh: dolfinx.mesh.Mesh, cracks: Sequence[Crack], stopped: dict, settings: dict | None
) -> list[RKEnrichment]:
    """The RK enrichment of the particles within ``radius`` of the growing tips (collective).

    Args:
        msh: The mesh.
        cracks: All cracks (their faces cut the RK functions).
        stopped: Tips that stopped growing, keys ``"<crack>:<end>"`` (no cloud there).
        settings: The output of :func:`check_tip_particles`; None: no cloud.

    Returns:
        ``[RKEnrichment]``, or ``[]`` without settings or growing tips.
    """
    if settings is None:
        return []
    tips = np.array([t.position for k, c in enumerate(cracks) for t in c.tips(msh)
                     if f"{k}:{t.end}" not in stopped]).reshape(-1, 2)
    if len(tips) == 0:
        return []
    r2 = settings["radius"] ** 2

    def near(x: np.ndarray) -> np.ndarray:
        d2 = (x[0][:, None] - tips[None, :, 0]) ** 2 + (x[1][:, None] - tips[None, :, 1]) ** 2
        return (d2 < r2).any(axis=1)

    particles = sprinkle(msh, settings["spacing"], where=near, anchor=(0.0, 0.0))
    return [RKEnrichment(particles, order=settings["order"], support=settings["support"],
                         cracks=list(cracks), diffraction_power=settings["diffraction_power"])]
