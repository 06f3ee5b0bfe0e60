"""Weight curves over time.

An :class:`Animation` is what a capture or a glTF "weights" channel gives: key times (T,),
weights (T,K) for named targets, optional extra channels (Live Link's head and eye rotations),
and the interpolation between keys — "step", "linear" or "cubicspline" (glTF's Hermite spline,
with in/out tangents per key).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

from ..validate import as_array, check_choice, check_memory, readonly
from ..errors import BlendrigError

__all__ = ["Animation", "INTERPOLATIONS"]

INTERPOLATIONS = ("step", "linear", "cubicspline")
#: The length units a take's translation channels may be in (those of :data:`blendrig.rig.UNITS`).
LENGTH_UNITS = ("m", "cm", "mm")


@dataclass(frozen=True, eq=False)
class Animation:
    """Weight curves.

    Parameters
    ----------
    times : (T,) array
        Key times in seconds, non-decreasing.
    weights : (T, K) array
    names : tuple of K str
    channels : mapping of str to (T,) arrays, optional
        Extra curves sampled at the same times (e.g. "HeadYaw").
    interpolation : "step", "linear" or "cubicspline"
    in_tangents, out_tangents : (T, K) arrays, optional
        Required for "cubicspline" (glTF's a_k and b_k, in weight units per second).
    units : "m", "cm", "mm" or None
        The length unit of the translation channels (a solve's HeadX/Y/Z are in its rig's
        units); None when unknown or when the take has none. The rate is :attr:`fps`.
    """

    times: np.ndarray
    weights: np.ndarray
    names: tuple[str, ...]
    channels: Mapping[str, np.ndarray] = field(default_factory=dict)
    interpolation: str = "linear"
    in_tangents: np.ndarray | None = None
    out_tangents: np.ndarray | None = None
    units: str | None = None

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        K = len(names)
        times = as_array(self.times, "times", (None,), copy=True)
        T = times.shape[0]
        if T == 0:
            raise BlendrigError("an animation needs at least one key; got 0 frames")
        if np.any(np.diff(times) < 0):
            bad = int(np.flatnonzero(np.diff(times) < 0)[0]) + 1
            raise BlendrigError(f"times must be non-decreasing; times[{bad}]={times[bad]} < times[{bad - 1}]={times[bad - 1]}")
        weights = as_array(self.weights, "weights", (T, K), copy=True)
        if len(set(names)) != K:
            raise BlendrigError("animation names must be unique")
        check_choice(self.interpolation, "interpolation", INTERPOLATIONS)
        if self.units is not None:
            check_choice(self.units, "units", LENGTH_UNITS)
        tang = []
        for label in ("in_tangents", "out_tangents"):
            v = getattr(self, label)
            if self.interpolation == "cubicspline" and v is None:
                v = np.zeros((T, K))
            tang.append(None if v is None else readonly(as_array(v, label, (T, K), copy=True)))
        chans = {str(k): readonly(as_array(v, f"channel {k!r}", (T,), copy=True)) for k, v in dict(self.channels).items()}
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        s("times", readonly(times))
        s("weights", readonly(weights))
        s("names", names)
        s("channels", MappingProxyType(chans))
        s("in_tangents", tang[0])
        s("out_tangents", tang[1])

    @property
    def T(self) -> int:
        return self.times.shape[0]

    @property
    def K(self) -> int:
        return len(self.names)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    @property
    def fps(self) -> float | None:
        """Mean key rate, or None for a single key."""
        return (self.T - 1) / self.duration if self.T > 1 and self.duration > 0 else None

    @classmethod
    def from_frames(cls, weights, names: Sequence[str], fps: float = 30.0, **kw) -> "Animation":
        """Evenly spaced keys at ``fps``."""
        if not fps > 0:
            raise BlendrigError(f"fps must be > 0; got {fps}")
        w = np.asarray(weights, dtype=np.float64)
        return cls(np.arange(len(w)) / fps, w, tuple(names), **kw)

    def sample(self, times) -> np.ndarray:
        """Weights (N,K) at ``times`` (clamped to the key range) under the interpolation."""
        t = as_array(times, "times", (None,))
        check_memory(_sample_bytes(t.shape[0], self.K), f"sampling {self.K} curves at {t.shape[0]} times")
        return _sample(self.times, self.weights, t, self.interpolation, self.in_tangents, self.out_tangents)

    def sample_channels(self, times) -> dict[str, np.ndarray]:
        t = as_array(times, "times", (None,))
        kind = "step" if self.interpolation == "step" else "linear"
        return {k: _sample(self.times, v[:, None], t, kind, None, None)[:, 0] for k, v in self.channels.items()}

    def resample(self, fps: float) -> "Animation":
        """Evenly spaced keys at ``fps`` over the same span, linear interpolation."""
        if not (isinstance(fps, (int, float, np.number)) and np.isfinite(fps) and fps > 0):
            raise BlendrigError(f"fps must be > 0 and finite; got {fps!r}")
        # size the request before allocating it: 1 s at 1e9 fps, or a time of 1e300, is a
        # small file asking for unbounded memory
        keys = np.floor(self.duration * float(fps) + 1e-9) + 1
        check_memory(_sample_bytes(keys, self.K + len(self.channels)),
                     f"resampling {self.duration:.6g} s at {float(fps):g} fps ({keys:.4g} keys of "
                     f"{self.K + len(self.channels)} curves)")
        n = int(keys)
        t = self.times[0] + np.arange(n) / fps
        return Animation(t, self.sample(t), self.names, self.sample_channels(t), "linear", units=self.units)

    def select(self, names: Sequence[str], *, fill: float = 0.0) -> "Animation":
        """Curves reordered to ``names``; names the animation lacks are filled with ``fill``."""
        idx = {n: i for i, n in enumerate(self.names)}
        cols = [self.weights[:, idx[n]] if n in idx else np.full(self.T, fill) for n in names]
        w = np.stack(cols, axis=1) if cols else np.zeros((self.T, 0))
        tang = {}
        if self.in_tangents is not None:
            for label in ("in_tangents", "out_tangents"):
                arr = getattr(self, label)
                tang[label] = np.stack([arr[:, idx[n]] if n in idx else np.zeros(self.T) for n in names], axis=1) if names else np.zeros((self.T, 0))
        return replace(self, weights=w, names=tuple(names), **tang)


def _sample_bytes(n: float, K: int) -> float:
    """Peak bytes of sampling K curves at n times: the (n, K) result and the interpolation's
    (n, K) temporaries (four of them for the cubic spline), plus the (n,) index arrays."""
    return float(n) * (6.0 * max(K, 1) + 6.0) * 8.0


def _sample(times, values, t, kind, a, b) -> np.ndarray:
    T = times.shape[0]
    if T == 1:
        return np.repeat(values[:1], t.shape[0], axis=0)
    t = np.clip(t, times[0], times[-1])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, T - 2)
    if kind == "step":
        i = np.where(t >= times[-1], T - 1, i)
        return values[i]
    t0, t1 = times[i], times[i + 1]
    dt = t1 - t0
    u = np.divide(t - t0, dt, out=np.zeros_like(t), where=dt > 0)[:, None]
    v0, v1 = values[i], values[i + 1]
    if kind == "linear":
        return v0 + (v1 - v0) * u
    # glTF cubic Hermite: p = (2u³−3u²+1)v0 + (u³−2u²+u)dt·b0 + (−2u³+3u²)v1 + (u³−u²)dt·a1
    u2, u3 = u * u, u * u * u
    d = dt[:, None]
    return ((2 * u3 - 3 * u2 + 1) * v0 + (u3 - 2 * u2 + u) * d * b[i]
            + (-2 * u3 + 3 * u2) * v1 + (u3 - u2) * d * a[i + 1])
