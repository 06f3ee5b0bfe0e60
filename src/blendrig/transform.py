"""Rigid and similarity transforms: the :class:`Similarity` type (the one head-pose type of every
result), rotation vectors (through :mod:`scipy.spatial.transform`) and the cross-product matrix
the pose fitters differentiate with. :mod:`blendrig.solve.rigid` fits similarities;
:mod:`blendrig.camera` projects what they produce."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validate import as_array, readonly
from .errors import BlendrigError, ShapeError

__all__ = ["Similarity", "rotation_angle", "rotation_from_vector", "rotation_vector", "skew"]


@dataclass(frozen=True, eq=False)
class Similarity:
    """``x -> scale * rotation @ x + translation``, one transform or a batch of T.

    Attributes
    ----------
    rotation : (3, 3) or (T, 3, 3) array
        Proper rotations (det +1).
    translation : (3,) or (T, 3) array
    scale : float array, () or (T,)

    ``np.asarray(sim)`` gives the homogeneous (4, 4) / (T, 4, 4) matrices.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: np.ndarray

    def __post_init__(self) -> None:
        R = np.array(self.rotation, dtype=np.float64)
        if R.ndim not in (2, 3) or R.shape[-2:] != (3, 3):
            raise ShapeError(f"rotation must have shape (3, 3) or (T, 3, 3); got {R.shape}")
        lead = R.shape[:-2]
        t = np.array(self.translation, dtype=np.float64)
        if t.shape != lead + (3,):
            raise ShapeError(f"translation must have shape {lead + (3,)} to match rotation; got {t.shape}")
        s = np.array(np.broadcast_to(np.asarray(self.scale, dtype=np.float64), lead))
        for name, arr in (("rotation", R), ("translation", t), ("scale", s)):
            object.__setattr__(self, name, readonly(arr))

    # ------------------------------------------------------------------ construction
    @classmethod
    def identity(cls, T: int | None = None) -> "Similarity":
        """The identity (one, or a batch of ``T``)."""
        lead = () if T is None else (T,)
        return cls(np.broadcast_to(np.eye(3), lead + (3, 3)), np.zeros(lead + (3,)), np.ones(lead))

    @classmethod
    def from_matrix(cls, matrix) -> "Similarity":
        """From homogeneous (4, 4) or (T, 4, 4) matrices ``[[sR, t], [0, 1]]``."""
        M = np.asarray(matrix, dtype=np.float64)
        if M.ndim not in (2, 3) or M.shape[-2:] != (4, 4):
            raise ShapeError(f"matrix must have shape (4, 4) or (T, 4, 4); got {M.shape}")
        A = M[..., :3, :3]
        s = np.cbrt(np.linalg.det(A))
        if np.any(s <= 0):
            raise BlendrigError("matrix must hold a positive scale times a proper rotation")
        return cls(A / s[..., None, None], M[..., :3, 3], s)

    # ------------------------------------------------------------------ use
    @property
    def batched(self) -> bool:
        return self.rotation.ndim == 3

    def __len__(self) -> int:
        if not self.batched:
            raise TypeError("a single Similarity has no len()")
        return self.rotation.shape[0]

    def __getitem__(self, index) -> "Similarity":
        if not self.batched:
            raise TypeError("a single Similarity cannot be indexed")
        return Similarity(self.rotation[index], self.translation[index], self.scale[index])

    def apply(self, points) -> np.ndarray:
        """Transform points: (N, 3) by one transform, (T, N, 3) by a batch (or one)."""
        p = as_array(points, "points", (None,) * np.ndim(points))
        if p.ndim < 2 or p.shape[-1] != 3:
            raise ShapeError(f"points must have shape (N, 3) or (T, N, 3); got {p.shape}")
        if self.batched:
            T = self.rotation.shape[0]
            if p.ndim == 2:
                p = np.broadcast_to(p, (T,) + p.shape)
            if p.ndim != 3 or p.shape[0] != T:
                raise ShapeError(f"points must have shape (N, 3) or ({T}, N, 3) for {T} transforms; "
                                 f"got {p.shape}")
            return (self.scale[:, None, None] * np.matmul(p, self.rotation.transpose(0, 2, 1))
                    + self.translation[:, None, :])
        return self.scale * (p @ self.rotation.T) + self.translation

    __call__ = apply

    def inverse(self) -> "Similarity":
        """``x -> R^T (x - t) / s``."""
        Rt = np.swapaxes(self.rotation, -1, -2)
        inv_s = 1.0 / self.scale
        t = -inv_s[..., None] * np.einsum("...ij,...j->...i", Rt, self.translation)
        return Similarity(Rt, t, inv_s)

    def compose(self, other: "Similarity") -> "Similarity":
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        R = np.matmul(self.rotation, other.rotation)
        s = self.scale * other.scale
        t = self.scale[..., None] * np.einsum("...ij,...j->...i", self.rotation, other.translation) \
            + self.translation
        return Similarity(R, t, s)

    def matrix(self) -> np.ndarray:
        """Homogeneous matrices (4, 4) or (T, 4, 4)."""
        lead = self.rotation.shape[:-2]
        M = np.zeros(lead + (4, 4))
        M[..., :3, :3] = self.scale[..., None, None] * self.rotation
        M[..., :3, 3] = self.translation
        M[..., 3, 3] = 1.0
        return M

    def __array__(self, dtype=None, copy=None):
        M = self.matrix()
        return M if dtype is None else M.astype(dtype)

    def __repr__(self) -> str:
        what = f"{len(self)} transforms" if self.batched else f"scale={float(self.scale):.6g}"
        return f"Similarity({what})"


def rotation_angle(R) -> np.ndarray:
    """Rotation angle in degrees of (…, 3, 3) rotation matrices (e.g. ``R_est @ R_true.T``)."""
    R = np.asarray(R, dtype=np.float64)
    # atan2(sin, cos) stays accurate near 0 where arccos of the trace loses half the digits
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return np.degrees(np.arctan2(np.linalg.norm(v, axis=-1) / 2.0, c))


def rotation_from_vector(rotvec) -> np.ndarray:
    """Rotation matrices (…, 3, 3) of rotation vectors (…, 3) (axis times angle in radians).

    The one conversion in the package, through :class:`scipy.spatial.transform.Rotation`.
    """
    from scipy.spatial.transform import Rotation  # lazily: scipy.spatial is slow to import

    v = np.asarray(rotvec, dtype=np.float64)
    if v.ndim < 1 or v.shape[-1] != 3:
        raise ShapeError(f"rotvec must have shape (..., 3); got {v.shape}")
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def rotation_vector(R) -> np.ndarray:
    """Rotation vectors (…, 3) of proper rotation matrices (…, 3, 3) (the inverse of
    :func:`rotation_from_vector`, angles in [0, π])."""
    from scipy.spatial.transform import Rotation

    M = np.asarray(R, dtype=np.float64)
    if M.ndim < 2 or M.shape[-2:] != (3, 3):
        raise ShapeError(f"R must have shape (..., 3, 3); got {M.shape}")
    return Rotation.from_matrix(M.reshape(-1, 3, 3)).as_rotvec().reshape(M.shape[:-2] + (3,))


def skew(v) -> np.ndarray:
    """Cross-product matrices ``[v]×`` (…, 3, 3) of vectors (…, 3): ``[v]× y = v × y``.

    The derivative the pose fitters need: a left increment ``R ← exp([δ]×) R`` moves a rotated
    point ``y = R x`` by ``δ × y = −[y]× δ`` to first order, so ``dy/dδ = −skew(y)``.
    """
    a = np.asarray(v, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ShapeError(f"v must have shape (..., 3); got {a.shape}")
    S = np.zeros(a.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -a[..., 2], a[..., 1]
    S[..., 1, 0], S[..., 1, 2] = a[..., 2], -a[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -a[..., 1], a[..., 0]
    return S
