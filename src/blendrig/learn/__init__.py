"""Learning rigs from data: personalized blendshapes from a capture session (paper 000).

* :func:`personalize` — the person's neutral and deltas by exact (ridge) linear regression,
  broken frames detected and excluded;
* :func:`augment` — add targets for what the rig cannot express (paper 000 §3.2);
* :class:`Autoencoder` — the autoencoder generation of §3.1.2 (needs PyTorch, extra ``[learn]``);
* :func:`retarget` — drive a rig with another performer's coefficients (§5);
* :mod:`blendrig.learn.experiment` — the real-data experiment with planted truth.
"""

from .augment import Augmentation, AugmentStep, augment
from .broken import BrokenReport, detect_broken, paper_rule
from .personalize import (ColumnReport, LRFit, Personalization, capture_weights, column_report,
                          fit_lr, personalize)
from .retarget import retarget
from .local import GlobalModel, LocalModel, Patches, make_patches
from .select import Selection, select_bases

__all__ = ["personalize", "fit_lr", "capture_weights", "column_report", "ColumnReport", "LRFit",
           "Personalization", "detect_broken", "paper_rule", "BrokenReport", "augment",
           "Augmentation", "AugmentStep", "retarget",
           "LocalModel", "GlobalModel", "Patches", "make_patches", "Selection", "select_bases"]
