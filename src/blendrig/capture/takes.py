"""Takes that came over the network: written as the capture writes its own (.csv, .npz, USD
with every channel; .glb baked on a rig), and played back out in real time.

:func:`record` gathers the frames of a :class:`~blendrig.capture.vmc.VmcReceiver` or
:class:`~blendrig.capture.livelink.LiveLinkReceiver` into a take; :func:`write_take` writes one;
:func:`play` sends a take through any sender (``send_frame(weights, channels, time)``) at its own
pace, once or looped.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import BlendrigError

__all__ = ["TAKE_SUFFIXES", "record", "write_take", "play"]

TAKE_SUFFIXES = (".csv", ".npz", ".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz")


def record(receiver, *, seconds: float | None = None, max_frames: int | None = None, stop=None):
    """Gather ``receiver``'s frames until ``seconds`` have passed, ``max_frames`` came, or
    ``stop()`` is true (else until Ctrl-C: the KeyboardInterrupt ends the gathering, not the
    take). Returns ``(Animation or None, interrupted)``."""
    from ._udp import take_from_frames

    if seconds is not None and not (np.isfinite(seconds) and seconds > 0):
        raise BlendrigError(f"seconds must be > 0; got {seconds!r}")
    frames = []
    end = None if seconds is None else time.perf_counter() + float(seconds)
    interrupted = False
    try:
        while True:
            left = 0.1 if end is None else min(0.1, end - time.perf_counter())
            if left <= 0:
                break
            receiver.wait(left)
            frames += receiver.poll()
            if max_frames is not None and len(frames) >= max_frames:
                frames = frames[:max_frames]
                break
            if stop is not None and stop():
                break
    except KeyboardInterrupt:
        interrupted = True
        frames += receiver.poll()
    return take_from_frames(frames), interrupted


def write_take(anim, path, *, rig=None, rig_file=None) -> list[str]:
    """Write take ``anim`` to ``path`` by its suffix (:data:`TAKE_SUFFIXES`); a .glb/.gltf needs
    ``rig`` (the curves are mapped onto its targets by name; ``rig_file``: the rig's own glb,
    edited so its scene is kept). Returns the lines naming what the file could not hold."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in TAKE_SUFFIXES:
        raise BlendrigError(f"{p}: cannot write a take as {suffix or 'no suffix'!r}; use {', '.join(TAKE_SUFFIXES)}")
    if suffix not in (".glb", ".gltf"):
        from ..io import save_weights

        save_weights(anim, p)
        return []
    if rig is None:
        raise BlendrigError(f"{p}: a glb take is baked on its rig: give the rig")
    from ..animation import Animation, map_to_rig

    fps = anim.fps or (max(1.0, (anim.T - 1) / anim.duration) if anim.duration > 0 else 30.0)
    even = anim.resample(fps) if anim.T > 1 else anim
    curves = map_to_rig(even, rig)
    notes = []
    m = None
    try:
        from ..names import map_names

        m = map_names(anim.names, rig.names)
    except BlendrigError:
        pass
    if m is not None and m.unmatched_source:
        notes.append(f"{p.name}: curves not on the rig, not written: {', '.join(list(m.unmatched_source)[:6])}")
    take = Animation(curves.times, curves.weights, rig.names, channels=even.sample_channels(curves.times))
    if rig_file is not None and Path(rig_file).suffix.lower() in (".glb", ".gltf"):
        from ..io.gltf.edit import edit_gltf

        edit = edit_gltf(rig_file, p, animation=take)
        for g, why in edit.motion.unbound.items():
            notes.append(f"{p.name}: {g} motion not written: {why}")
        if edit.motion.dropped:
            notes.append(f"{p.name}: channels not written: {', '.join(edit.motion.dropped)}")
    else:
        from ..io.gltf.write import write_gltf

        if take.channels:
            notes.append(f"{p.name}: the channels ({', '.join(list(take.channels)[:4])}) are not written: a glb "
                         "rebuilt from the rig has no head node (give a glb/gltf rig, or write .csv/.npz too)")
        write_gltf(rig, p, animation=Animation(take.times, take.weights, take.names))
    return notes


def play(anim, senders, *, loop: bool = False, seconds: float | None = None, fps: float | None = None,
         speed: float = 1.0, stop=None) -> dict:
    """Send ``anim`` through each of ``senders`` in real time: its curves and channels sampled
    at ``fps`` (default the take's own rate, else 30), once or, with ``loop``, again and again
    until ``seconds`` have passed or ``stop()`` is true (Ctrl-C ends it too). A frame that is
    due while the one before is still going out is sent at once (``late``), never skipped.
    Returns {frames, loops, late, seconds, interrupted}."""
    if anim.T < 1:
        raise BlendrigError("the take has no frames to play")
    if not (np.isfinite(speed) and speed > 0):
        raise BlendrigError(f"speed must be > 0; got {speed!r}")
    if seconds is not None and not (np.isfinite(seconds) and seconds > 0):
        raise BlendrigError(f"seconds must be > 0; got {seconds!r}")
    rate = fps or anim.fps or 30.0
    if not (np.isfinite(rate) and rate > 0):
        raise BlendrigError(f"fps must be > 0; got {fps!r}")
    t = anim.times[0] + np.arange(max(1, int(np.floor(anim.duration * rate + 1e-9)) + 1)) / rate
    W = anim.sample(t)
    C = anim.sample_channels(t)
    names = list(C)
    Cm = np.stack([np.asarray(C[n], np.float64) for n in names], axis=1) if names else np.zeros((len(t), 0))
    period = (t[-1] - t[0]) + 1.0 / rate  # a loop starts again one frame after the last
    sent = loops = late = 0
    start = time.perf_counter()
    interrupted = False
    try:
        while True:
            for i in range(len(t)):
                due = start + ((loops * period) + (t[i] - t[0])) / speed
                now = time.perf_counter()
                if seconds is not None and due - start >= seconds:
                    raise StopIteration
                if stop is not None and stop():
                    raise StopIteration
                if due > now:
                    time.sleep(due - now)
                elif now - due > 1.0 / rate:
                    late += 1
                ch = dict(zip(names, Cm[i]))
                for s in senders:
                    s.send_frame(W[i], ch, float(loops * period + t[i] - t[0]))
                sent += 1
            loops += 1
            if not loop:
                break
    except StopIteration:
        pass
    except KeyboardInterrupt:
        interrupted = True
    return {"frames": sent, "loops": loops, "late": late, "seconds": time.perf_counter() - start,
            "interrupted": interrupted, "fps": rate}
