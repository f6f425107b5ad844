"""Compactly supported window (kernel) functions for reproducing-kernel particle shape functions.

The window :math:`\\phi_a(x - x_I)` is the function :math:`\\Phi` of Li & Liu (2002), eqs. (11)
and (28)-(31): the reproducing-kernel construction multiplies it by a correction function, so its
normalisation constant is irrelevant (it cancels in :math:`M^{-1}`); only its shape and support
matter. All windows here are written on the normalised distance :math:`z \\ge 0` with support
:math:`z < 1`.

Two support shapes are offered for :math:`x \\in \\mathbb{R}^d`:

* ``"circular"`` (radial): :math:`\\phi(x - x_I) = w(z)`, :math:`z = |x - x_I| / a_I`.
* ``"tensor"`` (box): :math:`\\phi(x - x_I) = \\prod_i w(z_i)`, :math:`z_i = |x_i - x_{I,i}| / a_I`.

This module is pure NumPy (no dolfinx) so it can be tested on its own.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["KERNELS", "SHAPES", "check_kernel", "check_shape", "kernel_values", "window"]

KERNELS: tuple[str, ...] = ("cubic_spline", "quintic_spline", "gaussian")
"""Names of the available 1D windows."""

SHAPES: tuple[str, ...] = ("circular", "tensor")
"""Names of the available support shapes."""

_GAUSS_C = 0.4
_GAUSS_E1 = math.exp(-((1.0 / _GAUSS_C) ** 2))
_QUINTIC_SCALE = 243.0 / 66.0  # so that the quintic window has w(0) = 1


def check_kernel(kernel: str) -> str:
    """Return ``kernel`` if it names a known window, else raise.

    Args:
        kernel: Window name.

    Returns:
        The name, unchanged.

    Raises:
        ValueError: If ``kernel`` is not one of :data:`KERNELS`.
    """
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; valid choices are {', '.join(KERNELS)}")
    return kernel


def check_shape(shape: str) -> str:
    """Return ``shape`` if it names a known support shape, else raise.

    Args:
        shape: Support-shape name.

    Returns:
        The name, unchanged.

    Raises:
        ValueError: If ``shape`` is not one of :data:`SHAPES`.
    """
    if shape not in SHAPES:
        raise ValueError(f"unknown support shape {shape!r}; valid choices are {', '.join(SHAPES)}")
    return shape


def window(
    kernel: str, z: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Evaluate a 1D window :math:`w(z)` and its derivative :math:`w'(z)` for :math:`z \\ge 0`.

    The windows (all vanish for :math:`z \\ge 1`, all have :math:`w'(0) = 0`):

    * ``"cubic_spline"`` (cubic B-spline, :math:`C^2`):
      :math:`w = 2/3 - 4z^2 + 4z^3` for :math:`z \\le 1/2`,
      :math:`w = 4/3 - 4z + 4z^2 - 4z^3/3 = \\tfrac43 (1-z)^3` for :math:`1/2 < z < 1`.
      Evaluated as :math:`\\tfrac43 (1-z)_+^3 - \\tfrac{16}{3} (1/2-z)_+^3`.
    * ``"quintic_spline"`` (quintic B-spline scaled to support 1, :math:`C^4`), with
      :math:`q = 3z`: :math:`w \\propto (3-q)_+^5 - 6(2-q)_+^5 + 15(1-q)_+^5`, normalised to
      :math:`w(0) = 1`.
    * ``"gaussian"`` (truncated Gaussian, :math:`C^0` at the support edge), :math:`c = 0.4`:
      :math:`w = (e^{-(z/c)^2} - e^{-(1/c)^2}) / (1 - e^{-(1/c)^2})` for :math:`z < 1`.

    Args:
        kernel: One of :data:`KERNELS`.
        z: Normalised distances, any shape, :math:`z \\ge 0`.

    Returns:
        ``(w, dw_dz)``, float64 arrays of the shape of ``z``.

    Raises:
        ValueError: If ``kernel`` is unknown.
    """
    check_kernel(kernel)
    z = np.asarray(z, dtype=np.float64)
    if kernel == "cubic_spline":
        t1 = np.maximum(1.0 - z, 0.0)
        t2 = np.maximum(0.5 - z, 0.0)
        t1s = t1 * t1
        t2s = t2 * t2
        w = (4.0 / 3.0) * (t1s * t1) - (16.0 / 3.0) * (t2s * t2)
        dw = 16.0 * t2s - 4.0 * t1s
        return w, dw
    if kernel == "quintic_spline":
        t1 = np.maximum(1.0 - z, 0.0)
        t2 = np.maximum(2.0 / 3.0 - z, 0.0)
        t3 = np.maximum(1.0 / 3.0 - z, 0.0)
        t1q = t1 * t1
        t1q *= t1q
        t2q = t2 * t2
        t2q *= t2q
        t3q = t3 * t3
        t3q *= t3q
        w = _QUINTIC_SCALE * (t1q * t1 - 6.0 * (t2q * t2) + 15.0 * (t3q * t3))
        dw = -5.0 * _QUINTIC_SCALE * (t1q - 6.0 * t2q + 15.0 * t3q)
        return w, dw
    # gaussian
    inside = z < 1.0
    e = np.exp(-(np.minimum(z, 1.0) * (1.0 / _GAUSS_C)) ** 2)
    w = np.where(inside, (e - _GAUSS_E1) * (1.0 / (1.0 - _GAUSS_E1)), 0.0)
    dw = np.where(inside, (-2.0 / (_GAUSS_C**2 * (1.0 - _GAUSS_E1))) * z * e, 0.0)
    return w, dw


def _kernel_components(
    kernel: str,
    shape: str,
    dx: list[npt.NDArray[np.float64]],
    inv_a: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], list[npt.NDArray[np.float64]]]:
    """Window and gradient on component arrays (hot path; inputs already validated).

    Args:
        kernel: One of :data:`KERNELS`.
        shape: One of :data:`SHAPES`.
        dx: ``d`` arrays of :math:`x_i - x_{I,i}`, all of one shape ``S``.
        inv_a: :math:`1/a_I`, broadcastable to ``S``.

    Returns:
        ``(phi, [dphi/dx_1, ..., dphi/dx_d])``, each of shape ``S``.
    """
    if shape == "circular":
        r2 = dx[0] * dx[0]
        for c in dx[1:]:
            r2 = r2 + c * c
        r = np.sqrt(r2)
        w, dw = window(kernel, r * inv_a)
        # dphi/dx = w'(z) / (a r) (x - x_I); w'(0) = 0 for every kernel, so use r -> 1 at r = 0.
        fac = dw * inv_a / np.where(r > 0.0, r, 1.0)
        return w, [fac * c for c in dx]
    ws = []
    dws = []
    for c in dx:
        wi, dwi = window(kernel, np.abs(c) * inv_a)
        ws.append(wi)
        dws.append(dwi * inv_a * np.sign(c))
    d = len(dx)
    if d == 1:
        return ws[0], dws
    if d == 2:
        return ws[0] * ws[1], [dws[0] * ws[1], ws[0] * dws[1]]
    w01 = ws[0] * ws[1]
    return w01 * ws[2], [dws[0] * ws[1] * ws[2], ws[0] * dws[1] * ws[2], w01 * dws[2]]


def kernel_values(
    kernel: str, shape: str, dx: npt.ArrayLike, a: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Evaluate the window :math:`\\phi_a(x - x_I)` and its gradient with respect to :math:`x`.

    Circular support: :math:`\\phi = w(z)`, :math:`z = |x - x_I|/a`,
    :math:`\\nabla \\phi = w'(z) (x - x_I) / (a |x - x_I|)` (zero at :math:`x = x_I`, where
    :math:`w'(0) = 0`). Tensor support: :math:`\\phi = \\prod_i w(z_i)`,
    :math:`z_i = |x_i - x_{I,i}|/a`, :math:`\\partial_j \\phi =
    w'(z_j)\\,\\mathrm{sign}(x_j - x_{I,j})/a \\prod_{i \\ne j} w(z_i)`.

    This is the kernel :math:`\\Phi` of Li & Liu (2002), eqs. (28)-(31).

    Args:
        kernel: One of :data:`KERNELS`.
        shape: One of :data:`SHAPES`.
        dx: :math:`x - x_I`, shape ``(..., d)``.
        a: Support radii :math:`a_I > 0`, broadcastable to ``dx.shape[:-1]``.

    Returns:
        ``(phi, dphi)`` with shapes ``(...)`` and ``(..., d)``.

    Raises:
        ValueError: If ``kernel`` or ``shape`` is unknown.
    """
    check_kernel(kernel)
    check_shape(shape)
    dx = np.asarray(dx, dtype=np.float64)
    if dx.ndim < 1:
        raise ValueError("dx must have shape (..., d)")
    inv_a = 1.0 / np.asarray(a, dtype=np.float64)
    comps = [dx[..., i] for i in range(dx.shape[-1])]
    phi, dphi = _kernel_components(kernel, shape, comps, inv_a)
    phi = np.broadcast_to(phi, dx.shape[:-1])
    return np.array(phi), np.stack([np.broadcast_to(g, dx.shape[:-1]) for g in dphi], axis=-1)
