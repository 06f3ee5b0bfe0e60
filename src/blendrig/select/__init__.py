"""Base-expression selection and the local (patch) blendshape model (paper 003).

* :func:`select_bases` — the greedy Procrustes selection of §6.2 (:mod:`.greedy`); every scan
  is first carried onto the neutral (:func:`align_scans`, :mod:`.align`), and ``paper=True``
  runs the paper as written (each difference from the default in its docstring);
* :class:`LocalModel` — the patch model of §5 and its 3D fit (:mod:`.local`), with the 2D
  feature-point fit of §6.1 (:meth:`LocalModel.fit_points`);
* :class:`GlobalModel` — an ordinary whole-face model, for comparison.
"""

from .align import align_scans, face_size
from .greedy import MODELS, PAPER_SETTINGS, SelectionResult, reconstruction_errors, select_bases
from .local import GlobalModel, LocalModel, MeshFitResult, Patches, make_patches, vertex_uvs

__all__ = ["select_bases", "SelectionResult", "reconstruction_errors", "MODELS", "PAPER_SETTINGS",
           "LocalModel", "GlobalModel", "MeshFitResult", "Patches", "make_patches", "vertex_uvs",
           "align_scans", "face_size"]
