"""Personalized blendshapes from a capture session (paper 000).

* :func:`personalize_session` — the whole pipeline (generation, broken frames, augmentation),
  what ``blendrig personalize`` runs;
* :func:`personalize` — the person's neutral and deltas by exact (ridge) linear regression,
  broken frames detected and excluded (:mod:`.regression`, :mod:`.broken`);
* :func:`augment` — add targets for what the rig cannot express (§3.2, :mod:`.augment`);
* :class:`Autoencoder` — the autoencoder generation of §3.1.2 (needs PyTorch, extra ``[learn]``);
* :func:`retarget` — drive a rig with another performer's coefficients (§5, :mod:`.retarget`);
* :mod:`.lsq` — the chunked normal-equation sums every learner here is built on.

The planted-truth experiment that exercises all of it lives in
:mod:`blendrig.experiments.personalization`.
"""

from . import lsq  # noqa: F401 - the submodule, importable as personalize.lsq
from .augment import AugmentationResult, AugmentStep, augment
from .broken import BrokenFramesResult, detect_broken, paper_rule
from .regression import (ColumnsResult, LRFitResult, PersonalizationResult, capture_weights, column_report,
                         fit_lr, map_capture, personalize)
from .retarget import fit_drivers, retarget, retarget_weights
from .session import SessionResult, personalize_session

__all__ = ["personalize_session", "SessionResult", "personalize", "fit_lr", "capture_weights", "map_capture", "column_report",
           "ColumnsResult", "LRFitResult", "PersonalizationResult", "detect_broken", "paper_rule",
           "BrokenFramesResult", "augment", "AugmentationResult", "AugmentStep", "retarget",
           "retarget_weights", "fit_drivers", "Autoencoder"]


def __getattr__(name):
    # the autoencoder module imports torch only when used; importing it here stays cheap
    if name == "Autoencoder":
        from .autoencoder import Autoencoder

        return Autoencoder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
