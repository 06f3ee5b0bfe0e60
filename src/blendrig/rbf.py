"""Radial basis functions over weight space: the math of pose-space correctives (paper 001 §6.2–6.3).

A pose-space corrective keys corrective deltas ``D_p`` (V,3) at poses ``p`` in the space of a few
driver weights (``x = w[drivers]``) and interpolates them with a radial basis function

    c(x) = Σ_p C_p φ(|x − p| / ε)  [+ a_0 + Σ_i a_i x_i]

exact at every keyed pose: the coefficients solve ``Φ C = D`` (``Φ_pq = φ(|p − q|/ε)``), with the
affine term (``[Φ P; Pᵀ 0][C; a] = [D; 0]``, ``P = [1 | poses]``) when the kernel needs it.

Kernels, with ``r = |x − p| / ε`` and ``q = r²`` (each written as ``g(q)`` so its gradient
``2 g'(q) (x − p) / ε²`` is finite at the keys):

* ``gaussian`` ``exp(−r²)`` and ``inverse_multiquadric`` ``1/√(1 + r²)``: positive definite, no
  affine term by default; the correction fades away from the keys;
* ``multiquadric`` ``√(1 + r²)``, ``thin_plate`` ``r² log r`` (the Green's function of the
  biharmonic operator in two dimensions, 001 eq. 5) and ``cubic`` ``r³``: conditionally positive
  definite, so with the affine term by default (``polynomial=None`` picks the kernel's default);
  the correction is then affine far from the keys.

Only the driver weights enter the distance (the *weighted* pose space of [KM04] that 001 §6.3
describes: each corrective is a small local problem over the weights its keys involve, which
sidesteps the curse of dimensionality of one global interpolant over all K sliders).

The interpolant is linear in the keyed deltas: ``c(x) = Σ_p L_p(x) D_p`` with the *cardinal*
functions ``L(x) = b(x)ᵀ A⁻¹[:, :P]`` (``b(x) = [φ(|x − p|/ε)]_p`` [, 1, x]), ``L_p(q) = δ_pq`` at
the keys. So :func:`blendrig.evaluate.expand_weights` treats each keyed delta as one more linear
term with derived weight ``L_p(w)`` (keys with a zero delta, the neutral and the anchors, add no
term); :func:`rbf_terms` and :func:`rbf_gradient` are those weights and their derivatives. The
basis holds the sculpted deltas themselves, so files store what the artist sculpted. Imports
nothing of blendrig's but errors.
"""

from __future__ import annotations

import numpy as np

from .errors import BlendrigError

__all__ = ["KERNELS", "AFFINE_KERNELS", "kernel", "kernel_slope", "rbf_matrix", "rbf_cardinal", "rbf_coefficients",
           "rbf_terms", "rbf_gradient", "uses_affine"]

KERNELS = ("gaussian", "inverse_multiquadric", "multiquadric", "thin_plate", "cubic")
#: Kernels whose interpolation system needs the affine term (conditionally positive definite).
AFFINE_KERNELS = ("multiquadric", "thin_plate", "cubic")


def uses_affine(kernel_name: str, polynomial: bool | None) -> bool:
    """Whether the interpolant has the affine term: ``polynomial`` or the kernel's default."""
    return kernel_name in AFFINE_KERNELS if polynomial is None else bool(polynomial)


def kernel(name: str, q: np.ndarray) -> np.ndarray:
    """φ as a function of ``q = r²`` (r the scaled distance)."""
    q = np.asarray(q, dtype=np.float64)
    if name == "gaussian":
        return np.exp(-q)
    if name == "inverse_multiquadric":
        return 1.0 / np.sqrt(1.0 + q)
    if name == "multiquadric":
        return np.sqrt(1.0 + q)
    if name == "thin_plate":  # r² log r = q log(q) / 2, 0 at q = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(q > 0, 0.5 * q * np.log(np.where(q > 0, q, 1.0)), 0.0)
    if name == "cubic":
        return q ** 1.5
    raise BlendrigError(f"kernel must be one of {', '.join(KERNELS)}; got {name!r}")


def kernel_slope(name: str, q: np.ndarray) -> np.ndarray:
    """dφ/dq; where it is unbounded at q = 0 (thin plate) 0 is returned: the gradient
    ``2 φ'(q) (x − p)/ε²`` tends to 0 there."""
    q = np.asarray(q, dtype=np.float64)
    if name == "gaussian":
        return -np.exp(-q)
    if name == "inverse_multiquadric":
        return -0.5 * (1.0 + q) ** -1.5
    if name == "multiquadric":
        return 0.5 / np.sqrt(1.0 + q)
    if name == "thin_plate":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(q > 0, 0.5 * (np.log(np.where(q > 0, q, 1.0)) + 1.0), 0.0)
    if name == "cubic":
        return 1.5 * np.sqrt(q)
    raise BlendrigError(f"kernel must be one of {', '.join(KERNELS)}; got {name!r}")


def _sqdist(x: np.ndarray, poses: np.ndarray, width: float) -> np.ndarray:
    diff = x[:, None, :] - poses[None, :, :]
    return np.einsum("tpd,tpd->tp", diff, diff) / (width * width)


def rbf_matrix(poses, kernel_name: str, width: float, affine: bool) -> np.ndarray:
    """The interpolation system (P, P) or (P + 1 + d, P + 1 + d) with the affine term."""
    poses = np.asarray(poses, dtype=np.float64)
    P, d = poses.shape
    Phi = kernel(kernel_name, _sqdist(poses, poses, width))
    if not affine:
        return Phi
    A = np.zeros((P + 1 + d, P + 1 + d))
    A[:P, :P] = Phi
    A[:P, P] = A[P, :P] = 1.0
    A[:P, P + 1:] = poses
    A[P + 1:, :P] = poses.T
    return A


def rbf_cardinal(poses, kernel_name: str, width: float, affine: bool) -> np.ndarray:
    """``A⁻¹[:, :P]`` (n_sys, P): ``b(x) @`` it gives the cardinal functions L(x) (P,) whose
    combination ``Σ L_p D_p`` interpolates deltas D exactly at the poses. Raises when the keyed
    poses make the system singular."""
    poses = np.asarray(poses, dtype=np.float64)
    A = rbf_matrix(poses, kernel_name, width, affine)
    cond = np.linalg.cond(A)
    if not np.isfinite(cond) or cond > 1e12:
        hint = (" (the affine term needs the poses not to lie on one hyperplane: key the neutral and "
                "each driver alone)" if affine else " (poses too close for the width)")
        raise BlendrigError(f"the RBF system of the keyed poses is singular (condition {cond:.3g}) with "
                            f"kernel {kernel_name}, width {width:g}{hint}")
    eye = np.zeros((A.shape[0], poses.shape[0]))
    eye[np.arange(poses.shape[0]), np.arange(poses.shape[0])] = 1.0
    return np.linalg.solve(A, eye)  # A is symmetric: A⁻¹ e_p is row p of A⁻¹ too


def rbf_coefficients(poses, deltas, kernel_name: str, width: float, affine: bool) -> np.ndarray:
    """Coefficient shapes (n_sys, 3V): the P kernel coefficients, then (affine) a_0, a_1..a_d,
    of the interpolant of ``deltas`` (P, 3V)."""
    D = np.asarray(deltas, dtype=np.float64).reshape(np.shape(poses)[0], -1)
    return rbf_cardinal(poses, kernel_name, width, affine) @ D


def rbf_terms(x, poses, kernel_name: str, width: float, affine: bool) -> np.ndarray:
    """The kernel basis b(x) (T, n_sys) at driver weights ``x`` (T, d); times
    :func:`rbf_cardinal` it gives the cardinal functions."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    poses = np.asarray(poses, dtype=np.float64)
    phi = kernel(kernel_name, _sqdist(x, poses, width))
    if not affine:
        return phi
    return np.hstack([phi, np.ones((x.shape[0], 1)), x])


def rbf_gradient(x, poses, kernel_name: str, width: float, affine: bool) -> np.ndarray:
    """∂b/∂x, (T, n_sys, d)."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    poses = np.asarray(poses, dtype=np.float64)
    diff = x[:, None, :] - poses[None, :, :]
    slope = kernel_slope(kernel_name, _sqdist(x, poses, width))
    g = (2.0 / (width * width)) * slope[:, :, None] * diff
    if not affine:
        return g
    T, d = x.shape
    lin = np.zeros((T, 1 + d, d))
    lin[:, 1 + np.arange(d), np.arange(d)] = 1.0
    return np.concatenate([g, lin], axis=1)
