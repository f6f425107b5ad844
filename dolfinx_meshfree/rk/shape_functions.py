r"""Reproducing-kernel (RK) particle shape functions, batched and vectorised in NumPy.

The corrected kernel of Li & Liu (2002), eqs. (11)-(16) and (27)-(31),
:math:`\Psi_I(x) = P(x)^T M(x)^{-1} P(x_I)\, \phi_{a_I}(x - x_I)` with
:math:`M(x) = \sum_I P(x_I) P(x_I)^T \phi_{a_I}(x - x_I)`: the class that holds the particle
cloud and evaluates :math:`\Psi_I` and its derivatives (singular kernel: eqs. (73)-(74)).
NumPy/SciPy and the compiled kernel of :mod:`.compiled` (no dolfinx).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from . import compiled
from .basis import BasisTables, monomial_exponents
from .diffraction import Diffraction
from .evaluation import fill_groups
from .kernels import check_kernel, check_shape
from .moments import SingularMomentMatrixError, singular_moment_error
from .neighbours import find_candidates, median_spacing
from .singular import lone_points

__all__ = [
    "RKShapeFunctions",
    "RKValues",
    "SingularMomentMatrixError",
    "monomial_exponents",
]

_ON_SINGULAR = ("raise", "mask")


@dataclass
class RKValues:
    r"""RK shape-function values on groups of points.

    Attributes:
        phi: :math:`\Psi_I(x)`, shape ``(G, q, k)`` (``(n, k)`` from ``__call__``).
        dphi: :math:`\nabla \Psi_I(x)`, shape ``(G, q, k, d)``, or ``None`` if not requested.
        ok: ``False`` where the moment matrix failed (only with ``on_singular="mask"``; the values
            there are zero), shape ``(G, q)``.
        ddphi: Hessians :math:`\partial_j \partial_l \Psi_I(x)`, shape ``(G, q, k, d, d)``, or
            ``None`` unless ``derivatives=2``.
        stack: With ``evaluate(..., stacked=True)``: the array ``(G, q, 1 + d, k)``
            :math:`[\Psi; \partial_1\Psi; \dots]` of which ``phi`` and ``dphi`` are views.
    """

    phi: npt.NDArray[np.float64]
    dphi: npt.NDArray[np.float64] | None
    ok: npt.NDArray[np.bool_]
    ddphi: npt.NDArray[np.float64] | None = None
    stack: npt.NDArray[np.float64] | None = None


class RKShapeFunctions:
    r"""Reproducing-kernel shape functions :math:`\Psi_I` on a particle cloud.

    Args:
        points: Particle coordinates :math:`x_I`, shape ``(N, d)``, ``d`` in 1..3.
        radii: Support radius :math:`a_I > 0` per particle, shape ``(N,)`` (a scalar is broadcast).
        order: Degree :math:`n` of the reproduced polynomials: 0 (Shepard) to 3.
        kernel: Window name, see :data:`dolfinx_meshfree.rk.kernels.KERNELS`.
        shape: Support shape, ``"circular"`` or ``"tensor"``.
        cond_max: Largest accepted (estimated) condition number of the Jacobi-scaled moment
            matrix; beyond it the point counts as singular.
        singular: Optional boolean flag per particle, shape ``(N,)``: flagged particles get the
            singular window of eq. (73) (boundary singular kernel method, seed section 3.3.4),
            which makes every :math:`\Psi_J` interpolating there, :math:`\Psi_J(x_I) =
            \delta_{IJ}`, while the order-``order`` reproduction is kept (see
            :func:`~dolfinx_meshfree.rk.singular.singular_weights`). None or all False: the
            plain RK functions.
        singular_power: Exponent :math:`p > 0` of eq. (73) (measured clean for 0.5 .. 3);
            gradients at :math:`x_I` exist for :math:`p > 1` only (the default 2 gives smooth
            functions).
        crack_segments: Optional crack segments ``(S, 2, 2)`` (2D, circular supports): the
            windows are made discontinuous across them by the diffraction method
            (:mod:`~dolfinx_meshfree.rk.diffraction`, seed section 3.4), bent around
            ``crack_tips``; the functions still reproduce the polynomials of ``order`` on each
            side. None: continuous functions.
        crack_tips: The tips ``(T, 2)`` the windows diffract around (ends of the segments
            inside the body; none: the cracks block like the visibility criterion).
        segment_crack: Crack index of each segment (several cracks), default all 0.
        tip_crack: Crack index of each tip, default all 0.
        diffraction_power: The exponent :math:`\lambda \ge 1` of the diffracted distance
            (default 2: smoother windows at the tip).

    Raises:
        ValueError: On invalid input.
    """

    def __init__(
        self,
        points: npt.ArrayLike,
        radii: npt.ArrayLike,
        order: int,
        kernel: str = "cubic_spline",
        shape: str = "circular",
        cond_max: float = 1e12,
        singular: npt.ArrayLike | None = None,
        singular_power: float = 2.0,
        crack_segments: npt.ArrayLike | None = None,
        crack_tips: npt.ArrayLike | None = None,
        segment_crack: npt.ArrayLike | None = None,
        tip_crack: npt.ArrayLike | None = None,
        diffraction_power: float = 2.0,
    ) -> None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 1:
            pts = pts[:, None]
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise ValueError(f"points must have shape (N, d) with N > 0, got {pts.shape}")
        n, d = pts.shape
        if not 1 <= d <= 3:
            raise ValueError(f"points must be 1D, 2D or 3D (shape (N, d), d = 1..3), got d = {d}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contain non-finite coordinates")
        rad = np.asarray(radii, dtype=np.float64)
        if rad.ndim == 0:
            rad = np.full(n, float(rad))
        if rad.shape != (n,):
            raise ValueError(f"radii must have shape ({n},) (one per particle), got {rad.shape}")
        if not np.all(np.isfinite(rad) & (rad > 0.0)):
            raise ValueError("radii must be finite and > 0")
        if isinstance(order, bool) or int(order) != order or not 0 <= order <= 3:
            raise ValueError(f"order must be 0 (Shepard), 1, 2 or 3, got {order!r}")
        if not cond_max > 1.0:
            raise ValueError(f"cond_max must be > 1, got {cond_max!r}")
        self.singular_power = float(singular_power)
        if not (np.isfinite(self.singular_power) and self.singular_power > 0.0):
            raise ValueError(
                f"singular_power must be a finite p > 0 (eq. 73; default 2), got {singular_power!r}"
            )
        self.singular: npt.NDArray[np.bool_] | None = None
        if singular is not None:
            sg = np.asarray(singular)
            if sg.shape != (n,) or sg.dtype != np.bool_:
                raise ValueError(
                    f"singular must be a boolean array of shape ({n},) (one flag per particle), "
                    f"got dtype {sg.dtype} and shape {sg.shape}"
                )
            if sg.any():
                self.singular = np.ascontiguousarray(sg)
        self.diffraction: Diffraction | None = None
        if crack_segments is not None:
            if d != 2 or shape != "circular":
                raise ValueError("crack_segments (diffraction) need 2D points and circular "
                                 f"supports, got d = {d}, shape = {shape!r}")
            self.diffraction = Diffraction.build(
                crack_segments, np.zeros((0, 2)) if crack_tips is None else crack_tips,
                segment_crack, tip_crack, diffraction_power)
        self.kernel = check_kernel(kernel)
        self.shape = check_shape(shape)
        self.points = np.ascontiguousarray(pts)
        self.radii = np.ascontiguousarray(rad)
        self.order = int(order)
        self.dim = d
        self.cond_max = float(cond_max)
        # radius of the ball containing the support: a_I (circular) or sqrt(d) a_I (tensor box)
        self._reach_factor = 1.0 if shape == "circular" else float(np.sqrt(d))
        self._amax = float(rad.max()) * self._reach_factor
        self._tree = cKDTree(self.points)
        self._stree: cKDTree | None = None
        if self.singular is not None:
            self._sidx = np.flatnonzero(self.singular)
            self._stree = cKDTree(self.points[self._sidx])
        self.basis = BasisTables.build(d, self.order)
        self.exponents = self.basis.exponents
        self.m = self.basis.m
        self._spacing: float | None = None

    # ------------------------------------------------------------------------------------------
    # neighbour search
    # ------------------------------------------------------------------------------------------
    def candidates(
        self, centres: npt.ArrayLike, reach: npt.ArrayLike = 0.0
    ) -> npt.NDArray[np.int64]:
        r"""Particles whose support may reach within ``reach`` of each centre.

        Returns every particle :math:`I` with :math:`|c - x_I| < \rho_I + \text{reach}`, where
        :math:`\rho_I = a_I` for the circular shape and :math:`\rho_I = \sqrt{d}\, a_I` (the
        circumradius of the box :math:`\max_i |x_i - x_{I,i}| < a_I`) for the tensor shape. For the
        tensor shape this is a superset of the support (the extra entries evaluate to exactly 0);
        using :math:`a_I` there would miss the corners of the box.

        Args:
            centres: Centres, shape ``(G, d)``.
            reach: Extra distance per centre, scalar or ``(G,)`` (e.g. a cell's circumradius;
                0 for single points).

        Returns:
            ``(G, k)`` int64 particle indices, rows padded with -1, ``k`` the largest row count.
        """
        return find_candidates(
            self._tree, self.radii, self._reach_factor, self._amax, centres, reach
        )

    # ------------------------------------------------------------------------------------------
    # evaluation
    # ------------------------------------------------------------------------------------------
    def evaluate(
        self,
        x: npt.ArrayLike,
        cand: npt.ArrayLike,
        derivatives: int = 1,
        on_singular: str = "raise",
        stacked: bool = False,
    ) -> RKValues:
        r"""Evaluate :math:`\Psi_I` (and :math:`\nabla \Psi_I`) on groups of points.

        Implements Li & Liu (2002), eqs. (30)-(31) (see
        :func:`~dolfinx_meshfree.rk.evaluation.eval_chunk` for the shifted, scaled basis and the
        derivative formula). All ``q`` points of group ``g`` share the
        candidate list ``cand[g]``; entries that are -1 or whose window vanishes are exactly 0.

        Args:
            x: Evaluation points, shape ``(G, q, d)``.
            cand: Candidate particle indices per group, shape ``(G, k)``, padded with -1.
            derivatives: 0 (values), 1 (values and gradients) or 2 (also Hessians).
            on_singular: ``"raise"`` a :class:`SingularMomentMatrixError` if any moment matrix is
                singular / ill-conditioned, or ``"mask"``: set ``ok`` False and the values there
                to zero.
            stacked: With ``derivatives=1``: values and gradients in one array ``(G, q, 1 + d,
                k)`` (``RKValues.stack``; ``phi`` and ``dphi`` are views of it), the layout the
                assembler contracts, written directly by the compiled kernel.

        Returns:
            :class:`RKValues` with ``phi (G, q, k)``, ``dphi (G, q, k, d)`` or ``None``,
            ``ddphi (G, q, k, d, d)`` or ``None``, ``ok (G, q)``.

        Raises:
            SingularMomentMatrixError: If ``on_singular="raise"`` and some moment matrix fails.
            ValueError: On inconsistent shapes or options.
        """
        xa = np.asarray(x, dtype=np.float64)
        ca = np.asarray(cand)
        d = self.dim
        if xa.ndim != 3 or xa.shape[2] != d:
            raise ValueError(f"x must have shape (G, q, {d}), got {xa.shape}")
        if ca.ndim != 2 or ca.shape[0] != xa.shape[0]:
            raise ValueError(f"cand must have shape ({xa.shape[0]}, k), got {ca.shape}")
        if isinstance(derivatives, bool) or derivatives not in (0, 1, 2):
            raise ValueError(f"derivatives must be 0, 1 or 2, got {derivatives!r}")
        if on_singular not in _ON_SINGULAR:
            raise ValueError(
                f"on_singular must be one of {', '.join(_ON_SINGULAR)}, got {on_singular!r}"
            )
        if not np.all(np.isfinite(xa)):
            raise ValueError("x contains non-finite coordinates")
        ca = ca.astype(np.int64, copy=False)
        if ca.size and (ca.max() >= self.points.shape[0] or ca.min() < -1):
            raise ValueError("cand contains indices outside [-1, N)")
        g, q, _ = xa.shape
        k = ca.shape[1]
        # the compiled kernel writes every entry of its rows (zeros included), so when it
        # evaluates every group the tables need no zeroing first (2D linear: 6-10 % faster)
        compiled_only = (derivatives < 2 and self.singular is None and self.diffraction is None
                         and compiled.kernel(d, self.order) is not None)
        alloc = np.empty if compiled_only else np.zeros
        stack = alloc((g, q, 1 + d, k)) if stacked and derivatives == 1 else None
        if stack is not None:
            phi, dphi = stack[:, :, 0], stack[:, :, 1:].swapaxes(2, 3)
        else:
            phi = alloc((g, q, k))
            dphi = alloc((g, q, k, d)) if derivatives >= 1 else None
        ddphi = np.zeros((g, q, k, d, d)) if derivatives == 2 else None
        ok = np.ones((g, q), dtype=bool)
        if g * q * k == 0:
            if k == 0:
                ok[:] = False
                if on_singular == "raise" and g * q:
                    self._raise(xa.reshape(-1, d), np.zeros(g * q, np.int64),
                                np.full(g * q, np.inf), g * q)
            return RKValues(phi, dphi, ok, ddphi, stack)
        # A basis centred at the group centroid is ill-conditioned (like an unshifted basis) when
        # the group spreads over more than the supports; such groups are evaluated point by
        # point (centre = x), everything else shares one particle basis per group.
        far = np.zeros(g, dtype=bool)
        lone = None  # (g, q): points evaluated on their own (near a singular particle)
        if q > 1:
            fast = compiled.far_groups(xa, ca, self.radii, self.order)  # (the same test, one pass)
            if fast is not None:
                far = fast
            else:
                valid = ca >= 0
                rad = np.where(valid, self.radii[np.where(valid, ca, 0)], np.inf).min(axis=1)
                spread = np.linalg.norm(xa - xa.mean(axis=1, keepdims=True), axis=2).max(axis=1)
                far = spread > rad
        if self._stree is not None and q > 1:
            # a point near (or on) a singular particle: the group's centroid basis would
            # condition like the singular weight, so such points are evaluated on their own
            lone = lone_points(self._stree, self._sidx, self.radii, xa)
        single = np.repeat(far[:, None], q, axis=1)  # (g, q): points evaluated on their own
        if lone is not None:
            single |= lone
        bad_x, bad_nb, bad_cond = fill_groups(self, xa, ca, single, phi, dphi, ddphi, ok)
        if bad_x and on_singular == "raise":
            self._raise(
                np.concatenate(bad_x), np.concatenate(bad_nb), np.concatenate(bad_cond), g * q
            )
        return RKValues(phi, dphi, ok, ddphi, stack)

    def __call__(
        self, x: npt.ArrayLike, derivatives: int = 1, on_singular: str = "raise"
    ) -> tuple[npt.NDArray[np.int64], RKValues]:
        """Evaluate at independent points: per-point candidates, then :meth:`evaluate`.

        Args:
            x: Points, shape ``(n, d)``.
            derivatives: 0, 1 or 2.
            on_singular: ``"raise"`` or ``"mask"`` (see :meth:`evaluate`).

        Returns:
            ``(idx, values)``: ``idx (n, k)`` particle indices padded with -1, and
            :class:`RKValues` with ``phi (n, k)``, ``dphi (n, k, d)``, ``ok (n,)`` and
            ``ddphi (n, k, d, d)`` (if ``derivatives=2``).
        """
        xa = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)
        idx = self.candidates(xa, 0.0)
        vals = self.evaluate(xa[:, None, :], idx, derivatives, on_singular)
        return idx, RKValues(
            vals.phi[:, 0],
            None if vals.dphi is None else vals.dphi[:, 0],
            vals.ok[:, 0],
            None if vals.ddphi is None else vals.ddphi[:, 0],
        )

    # ------------------------------------------------------------------------------------------
    # diagnostics
    # ------------------------------------------------------------------------------------------
    def particle_spacing(self) -> float:
        """Median nearest-neighbour distance of the particles (computed once, lazily)."""
        if self._spacing is None:
            self._spacing = median_spacing(self._tree, self.points)
        return self._spacing

    def _raise(
        self,
        pts: npt.NDArray[np.float64],
        nb: npt.NDArray[np.int64],
        cond: npt.NDArray[np.float64],
        n_total: int,
    ) -> None:
        """Build and raise the :class:`SingularMomentMatrixError` for the bad points ``pts``."""
        raise singular_moment_error(
            pts, nb, cond, n_total, self.radii, self.particle_spacing(), self.cond_max,
            self.order, self.m,
        )
