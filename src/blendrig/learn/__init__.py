"""Deprecated: ``blendrig.learn`` held two papers in one room. Use :mod:`blendrig.personalize`
(paper 000), :mod:`blendrig.select` (paper 003) and :mod:`blendrig.experiments`.

The old names still resolve (with a DeprecationWarning): ``blendrig.learn.personalize`` and
friends are the new modules under their old names.
"""

from __future__ import annotations

import importlib
import sys
import warnings

warnings.warn("blendrig.learn is deprecated: use blendrig.personalize, blendrig.select and "
              "blendrig.experiments", DeprecationWarning, stacklevel=2)

# old submodule -> new module
_MOVED = {
    "personalize": "blendrig.personalize.regression",
    "augment": "blendrig.personalize.augment",
    "broken": "blendrig.personalize.broken",
    "retarget": "blendrig.personalize.retarget",
    "autoencoder": "blendrig.personalize.autoencoder",
    "select": "blendrig.select.greedy",
    "local": "blendrig.select.local",
    "experiment": "blendrig.experiments.personalization",
}
# old package-level name -> the package that now holds it
_NAMES = {name: "blendrig.personalize" for name in (
    "personalize", "fit_lr", "capture_weights", "column_report", "ColumnReport", "LRFit",
    "Personalization", "detect_broken", "paper_rule", "BrokenReport", "augment", "Augmentation",
    "AugmentStep", "retarget")}
_NAMES.update({name: "blendrig.select" for name in (
    "LocalModel", "GlobalModel", "Patches", "make_patches", "Selection", "select_bases")})


def _install() -> None:
    for old, new in _MOVED.items():
        full = f"{__name__}.{old}"
        if full not in sys.modules:
            sys.modules[full] = importlib.import_module(new)


def __getattr__(name):
    if name in _NAMES:
        return getattr(importlib.import_module(_NAMES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_install()
