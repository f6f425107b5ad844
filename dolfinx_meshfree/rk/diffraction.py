r"""RK windows made discontinuous across cracks by the diffraction method (seed section 3.4).

The visibility criterion of Belytschko et al. (seed section 3.4, refs. [60, 246]) cuts the
window :math:`\phi_I(x)` wherever the segment :math:`x_I \to x` crosses a crack. That is the
wanted discontinuity across the crack faces, but it also cuts the window along the *shadow
line* (the ray from :math:`x_I` through the tip), an artificial discontinuity ahead of the tip
inside the body. The diffraction method (Organ, Fleming, Terry & Belytschko 1996) instead
measures the distance *around* the tip :math:`x_c` for such pairs,

.. math::

    d_I(x) = \Big(\frac{s_1 + s_2(x)}{s_0(x)}\Big)^{\lambda} s_0(x), \qquad
    s_0 = |x - x_I|,\ s_1 = |x_I - x_c|,\ s_2 = |x - x_c|,

and evaluates the window at :math:`z = d_I / a_I`. On the shadow line :math:`s_1 + s_2 = s_0`,
so :math:`d_I = s_0` and, for :math:`\lambda \ge 1`, also :math:`\nabla d_I = \nabla s_0`
there: the window and its gradient are continuous everywhere except across the crack faces
(where :math:`d_I` jumps from :math:`s_0` to the path around the tip). :math:`\lambda = 2`
(the default of the callers) gives smoother windows near the tip. The RK correction built on
these windows still reproduces the polynomials of its order at every point (the moment
equations of seed eqs. (37)–(39) hold for any positive windows), i.e. on each side of the
crack, and :math:`\Psi_I` jumps across the faces for the particles whose support straddles
them. (The other option, multiplying a continuous RK function by a Heaviside step, is
discontinuous along the crack's *extension* line for the particles whose support covers the
tip: a second artificial discontinuity ahead of the tip.)

Gradient (for the RK gradients):

.. math::

    \nabla d = \lambda L^{\lambda-1} s_0^{1-\lambda}\, \frac{x - x_c}{s_2}
             + (1 - \lambda) L^{\lambda} s_0^{-\lambda}\, \frac{x - x_I}{s_0},
    \qquad L = s_1 + s_2 .

Several cracks: a pair blocked by crack :math:`c` takes the shortest path around one of the
tips of :math:`c` (a crack without tips, e.g. a through cut, blocks completely: :math:`d =
\infty`); a pair blocked by several cracks takes the largest of these distances. Paths that
would themselves cross the crack (a strongly kinked crack within one support) are not
followed further. Pure NumPy on plain arrays (no crack objects: this layer sits below
``fracture``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .kernels import window

__all__ = ["Diffraction", "diffraction_windows"]


@dataclass(frozen=True)
class Diffraction:
    r"""The crack geometry seen by diffracted RK windows (plain arrays, 2D).

    Attributes:
        segments: Crack segments ``(S, 2, 2)`` (start, end).
        segment_crack: Crack index of each segment ``(S,)``.
        tips: Diffraction points (the crack tips inside the body) ``(T, 2)``.
        tip_crack: Crack index of each tip ``(T,)``.
        power: The exponent :math:`\lambda \ge 1`.
    """

    segments: npt.NDArray[np.float64]
    segment_crack: npt.NDArray[np.int64]
    tips: npt.NDArray[np.float64]
    tip_crack: npt.NDArray[np.int64]
    power: float

    @classmethod
    def build(
        cls,
        segments: npt.ArrayLike,
        tips: npt.ArrayLike,
        segment_crack: npt.ArrayLike | None = None,
        tip_crack: npt.ArrayLike | None = None,
        power: float = 2.0,
    ) -> Diffraction:
        r"""Validate and store the crack geometry.

        Args:
            segments: ``(S, 2, 2)`` crack segments.
            tips: ``(T, 2)`` tips (may be empty: the cracks then block completely).
            segment_crack: Crack index per segment (default: all one crack).
            tip_crack: Crack index per tip (default: all one crack).
            power: :math:`\lambda \ge 1` (1: path length; 2: smoother windows).

        Raises:
            ValueError: On malformed arrays or :math:`\lambda < 1`.
        """
        seg = np.asarray(segments, dtype=np.float64)
        if seg.ndim != 3 or seg.shape[1:] != (2, 2) or len(seg) == 0:
            raise ValueError(
                f"crack_segments must have shape (S, 2, 2) with S > 0 (2D segments), "
                f"got {seg.shape}"
            )
        tp = np.asarray(tips, dtype=np.float64).reshape(-1, 2)
        if not (np.all(np.isfinite(seg)) and np.all(np.isfinite(tp))):
            raise ValueError("crack_segments and crack_tips must be finite")
        sc = np.zeros(len(seg), np.int64) if segment_crack is None else np.asarray(
            segment_crack, dtype=np.int64).reshape(len(seg))
        tc = np.zeros(len(tp), np.int64) if tip_crack is None else np.asarray(
            tip_crack, dtype=np.int64).reshape(len(tp))
        if not (np.isfinite(power) and power >= 1.0):
            raise ValueError(
                f"diffraction_power must be >= 1 (lambda of the diffraction method: 1 or 2; "
                f"below 1 the window gradient jumps on the shadow line), got {power!r}"
            )
        return cls(np.ascontiguousarray(seg), sc, np.ascontiguousarray(tp), tc, float(power))


def _blocked_by(
    x: npt.NDArray[np.float64], xp: npt.NDArray[np.float64], seg: npt.NDArray[np.float64]
) -> npt.NDArray[np.bool_]:
    r"""Pairs ``(x, x_I)`` whose open segment :math:`x_I \to x` properly crosses ``seg``.

    With :math:`x_I + t\,(x - x_I) = A + u\,(B - A)`: blocked iff :math:`0 < t < 1` and
    :math:`0 \le u \le 1` (a particle or a point *on* the crack line is not blocked, so the
    decision is the same from both sides; a ray through a polyline vertex is caught by one of
    the two segments).

    Args:
        x: Points ``(g, q, 1, 2)``.
        xp: Particles ``(g, 1, k, 2)``.
        seg: One segment ``(2, 2)``.
    """
    a, s = seg[0], seg[1] - seg[0]
    r0 = x[..., 0] - xp[..., 0]
    r1 = x[..., 1] - xp[..., 1]
    den = r0 * s[1] - r1 * s[0]
    e0 = a[0] - xp[..., 0]
    e1 = a[1] - xp[..., 1]
    tn = e0 * s[1] - e1 * s[0]  # t * den
    un = e0 * r1 - e1 * r0  # u * den
    sg = np.sign(den)
    tn, un, ad = tn * sg, un * sg, np.abs(den)
    return (ad > 0.0) & (tn > 0.0) & (tn < ad) & (un >= 0.0) & (un <= ad)


def diffraction_windows(
    diff: Diffraction,
    kernel: str,
    x: npt.NDArray[np.float64],
    xp: npt.NDArray[np.float64],
    valid: npt.NDArray[np.bool_],
    inv_a: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64],
    dw: list[npt.NDArray[np.float64]],
    reach: float,
    deriv: bool,
) -> bool:
    """Replace, in place, the windows of the blocked pairs by the diffracted ones.

    Args:
        diff: The crack geometry.
        kernel: Window name (circular supports).
        x: Evaluation points ``(g, q, 2)``.
        xp: Candidate particles ``(g, k, 2)``.
        valid: Candidate slots that are particles ``(g, k)``.
        inv_a: Inverse support radii ``(g, k)``.
        w: Windows ``(g, q, k)`` (overwritten where blocked).
        dw: Their gradient components, two arrays ``(g, q, k)`` (overwritten where blocked).
        reach: Largest support radius (only segments within it of the points are tested).
        deriv: Whether the gradients are needed.

    Returns:
        True if some pair of the chunk is blocked.
    """
    lo = x.reshape(-1, 2).min(axis=0) - reach
    hi = x.reshape(-1, 2).max(axis=0) + reach
    seg = diff.segments
    near = np.all((seg.max(axis=1) >= lo) & (seg.min(axis=1) <= hi), axis=1)
    if not near.any():
        return False
    xs, xq = x[:, :, None, :], xp[:, None, :, :]
    blocked_any = np.zeros(w.shape, dtype=bool)
    cracks = np.unique(diff.segment_crack[near])
    per_crack = []
    for c in cracks:
        blk = np.zeros(w.shape, dtype=bool)
        for j in np.flatnonzero(near & (diff.segment_crack == c)):
            blk |= _blocked_by(xs, xq, seg[j])
        blk &= valid[:, None, :] & (w > 0.0)  # only pairs inside the plain support matter
        if blk.any():
            per_crack.append((c, blk))
            blocked_any |= blk
    if not per_crack:
        return False
    gi, qi, ki = np.nonzero(blocked_any)
    xb, pb = x[gi, qi], xp[gi, ki]  # (nb, 2)
    dvec0 = xb - pb
    s0 = np.linalg.norm(dvec0, axis=1)
    lam = diff.power
    d = np.zeros(len(gi))
    grad = np.zeros((len(gi), 2))
    for c, blk in per_crack:
        mine = blk[gi, qi, ki]
        tips = diff.tips[diff.tip_crack == c]
        if len(tips) == 0:  # no way around: visibility
            dc = np.where(mine, np.inf, 0.0)
            gc = np.zeros((len(gi), 2))
        else:
            s1 = np.linalg.norm(pb[:, None, :] - tips[None], axis=2)  # (nb, T)
            v2 = xb[:, None, :] - tips[None]
            s2 = np.linalg.norm(v2, axis=2)
            t = np.argmin(s1 + s2, axis=1)
            r = np.arange(len(gi))
            s1, s2, v2 = s1[r, t], s2[r, t], v2[r, t]
            L = s1 + s2
            ratio = L / s0
            dc = np.where(mine, ratio**lam * s0, 0.0)
            g2 = v2 / np.maximum(s2, 1e-300)[:, None]
            g0 = dvec0 / s0[:, None]
            gc = (lam * ratio ** (lam - 1.0))[:, None] * g2 + ((1.0 - lam) * ratio**lam)[
                :, None
            ] * g0
        take = mine & (dc > d)
        d = np.where(take, dc, d)
        grad = np.where(take[:, None], gc, grad)
    ia = inv_a[gi, ki]
    finite = np.isfinite(d)
    wb, dwb = window(kernel, np.where(finite, d * ia, 2.0))
    w[gi, qi, ki] = wb
    if deriv:
        fac = dwb * ia
        dw[0][gi, qi, ki] = fac * grad[:, 0]
        dw[1][gi, qi, ki] = fac * grad[:, 1]
    return True
