"""Base-expression selection and the local (patch) blendshape model (paper 003).

* :func:`select_bases` — the greedy Procrustes selection of §6.2 (:mod:`.greedy`);
* :class:`LocalModel` — the patch model of §5 and its 3D fit (:mod:`.local`), with the 2D
  feature-point fit of §6.1 (:meth:`LocalModel.fit_points`);
* :class:`GlobalModel` — an ordinary whole-face model, for comparison.
"""

from .greedy import MODELS, Selection, reconstruction_errors, select_bases
from .local import GlobalModel, LocalModel, MeshFit, Patches, make_patches, vertex_uvs

__all__ = ["select_bases", "Selection", "reconstruction_errors", "MODELS", "LocalModel",
           "GlobalModel", "MeshFit", "Patches", "make_patches", "vertex_uvs"]
