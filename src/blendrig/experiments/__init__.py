"""The papers' experiments: planted-truth harnesses built from real data (ICT-FaceKit, a Live
Link take). The demo, the benchmarks and the real-data tests run them; the library core never
imports them.

* :mod:`.personalization` — paper 000's experiment (a planted person captured with noise and
  broken frames, personalized, augmented and retargeted);
* :mod:`.ict` — facts about the ICT-FaceKit model the experiments rely on.
"""
