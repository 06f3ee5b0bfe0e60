"""Studio scale: many takes on Dask, captures larger than memory (the ``[batch]`` extra).

* :func:`run_batch` runs a manifest (:mod:`.manifest`) of solve / eval / personalize /
  transfer takes on a Dask ``LocalCluster`` or an existing scheduler, one task per take, with
  resume records (:mod:`.records`) and a JSON + HTML report (``blendrig batch``);
* a worker keeps the rigs it loaded and computes each take on one thread (:mod:`.worker`);
* long solve takes are split by frames and solved on several workers (:mod:`.chunked`);
* ``--backend torch`` (eval, solve) and ``--lr-only`` (personalize) (:mod:`.modes`);
* :func:`fit_lr_chunked` is personalization's linear regression (paper 000 §3.1.1) as a
  reduction of the normal sums over frame chunks, for captures larger than memory
  (:mod:`.lr`, :mod:`.frames`);
* :mod:`.torch_backend`: batched evaluation and bounded solve in PyTorch (CPU or GPU).

Dask is imported only when a batch runs; the chunked LR runs without it. A take's options are
``blendrig COMMAND``'s: they are read with the command line's grammar, which the CLI hands to
the batch when it loads (:class:`blendrig.batch.take.CommandLine`; ``run_batch(command_line=)``
takes another). The batch imports no CLI module; :mod:`.take` and :mod:`.files` are its bottom
layer.
"""

from __future__ import annotations

from importlib import import_module

__all__ = ["run_batch", "BatchResult", "read_manifest", "open_frames", "FrameSource", "normal_sums",
           "fit_lr_chunked"]

_HOMES = {"run_batch": "runner", "BatchResult": "runner", "read_manifest": "manifest",
          "open_frames": "frames", "FrameSource": "frames", "normal_sums": "lr", "fit_lr_chunked": "lr"}


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(import_module(f"{__name__}.{_HOMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
