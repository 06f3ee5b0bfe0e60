"""The HTML reports and the figures in them, on one page shell (:mod:`.page`).

The stages compute (:mod:`blendrig.analysis` the numbers, :mod:`blendrig.select`,
:mod:`blendrig.discover`, :mod:`blendrig.transfer`, :mod:`blendrig.personalize` their results);
this package draws and writes them, above all of them and below the CLI, the viewer and batch:

* :mod:`.page` — the one shell: head, style, heading, sections, tables, embedded pictures;
* :mod:`.plots` — headless matplotlib figures written as PNG;
* :mod:`.personalize` — ``blendrig personalize --report`` (paper 000's tables and figures);
* :mod:`.rig` — ``blendrig analyze --report`` (paper 001 §7);
* :mod:`.select` — ``blendrig select --report`` (paper 003);
* :mod:`.discover` — ``blendrig discover --report`` (SPLOCS against PCA and ICA);
* :mod:`.transfer` — the contact sheets of ``blendrig transfer`` / ``retarget --report``.

Modules import matplotlib and the renderer on first use, so ``import blendrig.report`` is cheap.
"""

__all__ = ["page", "plots", "personalize", "rig", "select", "discover", "transfer"]
