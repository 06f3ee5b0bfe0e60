"""Fixtures for tests, benchmarks and examples: synthetic inputs with known truth.

Not part of the library: no module of blendrig imports this package (``experiments/``, the
tests, the benchmarks and the README's recipes may).

* :mod:`.avatar` — a small synthetic web avatar (glb: a skinned head with eyes, teeth, ARKit
  morph targets, textures), written in code so the tests need no downloaded file;
* :mod:`.planted_capture` — a rig driven by a performance and rendered to frames with a slow
  head motion: every capture driver's curves compared with the weights that made the pictures;
* :mod:`.planted_emotion` — labelled expression weights and poses, planted truth for the
  expression model of paper 004.
"""

__all__ = ["avatar", "planted_capture", "planted_emotion"]
