"""The One Euro filter (Casiez, Roussel and Vogel, CHI 2012): the default smoothing of a live
take, causal and with little lag.

Each channel is an exponential low-pass whose cut-off rises with the channel's speed: still,
it cuts at ``min_cutoff`` Hz (jitter removed); moving, at ``min_cutoff + beta·|speed|`` (the
motion passes with little lag). The speed is itself low-passed at ``d_cutoff`` Hz. With a time
step ``dt`` a low-pass at cut-off ``fc`` mixes ``a = 1 / (1 + 1/(2π fc dt))`` of the new value.

Written here (a few lines, vectorised over the channels) rather than taken from the
``oneeurofilter`` package, which the tests use as the reference: that one filters one scalar per
Python object (57 objects for a rig), treats a time stamp of 0 as "no time stamp", and its
``reset`` keeps the last filtered value, so the first speed after a reset is measured from
before it. The speed is taken from the previous *filtered* value, as that package does.

Kalman (causal) and RTS (offline, no lag) for files are :mod:`blendrig.solve.filters`.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError

__all__ = ["OneEuroFilter", "one_euro", "DEFAULTS"]

#: The defaults for weight curves at a camera's rate, chosen on the planted take of
#: ``benchmarks/bench_capture.py`` (jitter on a still face against lag on a fast jaw opening).
DEFAULTS = {"min_cutoff": 1.0, "beta": 1.0, "d_cutoff": 1.0}


def _alpha(cutoff, dt):
    return 1.0 / (1.0 + 1.0 / (2.0 * np.pi * cutoff * dt))


class OneEuroFilter:
    """A causal One Euro filter over C channels, one frame at a time.

    Parameters
    ----------
    min_cutoff : float > 0     Hz: the cut-off of a still channel (lower: less jitter)
    beta : float >= 0          how fast the cut-off rises with speed (higher: less lag)
    d_cutoff : float > 0       Hz: the cut-off of the speed estimate
    fps : float > 0            the rate assumed where no times are given (or they do not increase)

    >>> f = OneEuroFilter()
    >>> y = f([0.2, 0.5], t=0.0)   # (C,) in, (C,) out
    """

    def __init__(self, min_cutoff: float = DEFAULTS["min_cutoff"], beta: float = DEFAULTS["beta"],
                 d_cutoff: float = DEFAULTS["d_cutoff"], fps: float = 30.0):
        for name, v, low in (("min_cutoff", min_cutoff, 0.0), ("d_cutoff", d_cutoff, 0.0), ("fps", fps, 0.0)):
            if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and v > low):
                raise BlendrigError(f"{name} must be a number > 0; got {v!r}")
        if not (isinstance(beta, (int, float, np.floating, np.integer)) and np.isfinite(beta) and beta >= 0):
            raise BlendrigError(f"beta must be a number >= 0; got {beta!r}")
        self.min_cutoff, self.beta, self.d_cutoff = float(min_cutoff), float(beta), float(d_cutoff)
        self.fps = float(fps)
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next frame passes as it is."""
        self._x = None
        self._dx = None
        self._t = None

    def __call__(self, x, t: float | None = None) -> np.ndarray:
        x = np.asarray(x, np.float64)
        if x.ndim != 1:
            raise BlendrigError(f"x must be one frame (C,); got shape {x.shape}")
        if self._x is not None and x.shape != self._x.shape:
            raise BlendrigError(f"x must have shape {self._x.shape} (the channels so far); got {x.shape}")
        if not np.isfinite(x).all():  # a value that is not a number: hold the channel
            x = np.where(np.isfinite(x), x, self._x if self._x is not None else 0.0)
        if self._x is None:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), t
            return x.copy()
        dt = 1.0 / self.fps
        if t is not None and self._t is not None and t > self._t:
            dt = float(t) - float(self._t)
        self._t = t if t is not None else (None if self._t is None else self._t + dt)
        dx = (x - self._x) / dt
        self._dx = self._dx + _alpha(self.d_cutoff, dt) * (dx - self._dx)
        a = _alpha(self.min_cutoff + self.beta * np.abs(self._dx), dt)
        self._x = self._x + a * (x - self._x)
        return self._x.copy()


def one_euro(values, *, times=None, fps: float = 30.0, min_cutoff: float = DEFAULTS["min_cutoff"],
             beta: float = DEFAULTS["beta"], d_cutoff: float = DEFAULTS["d_cutoff"]) -> np.ndarray:
    """The causal One Euro filter over a whole take: ``values`` (T, C) (or (T,)) at ``times``
    (T,) seconds (else ``fps``); returns the same shape, what a live take would have sent."""
    V = np.asarray(values, np.float64)
    flat = V.ndim == 1
    if flat:
        V = V[:, None]
    if V.ndim != 2:
        raise BlendrigError(f"values must be (T, C) or (T,); got shape {np.shape(values)}")
    if times is not None:
        times = np.asarray(times, np.float64)
        if times.shape != (V.shape[0],):
            raise BlendrigError(f"times must have shape ({V.shape[0]},); got {times.shape}")
    f = OneEuroFilter(min_cutoff, beta, d_cutoff, fps)
    out = np.empty_like(V)
    for i in range(V.shape[0]):
        out[i] = f(V[i], None if times is None else float(times[i]))
    return out[:, 0] if flat else out
