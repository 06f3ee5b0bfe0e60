"""The commands of ``blendrig``: which module of :mod:`blendrig.cli` holds each, and its summary.

A table alone, so that the grammar handed to the batch (:mod:`blendrig.cli._grammar`) reads it
without importing the package's entry point.
"""

from __future__ import annotations

__all__ = ["COMMANDS"]

# command name -> (module in blendrig.cli, one-line summary shown by `blendrig --help`).
# The order here is the order in the help text.
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("info", "describe a rig: sizes, parts, targets, how much each moves, its animation"),
    "convert": ("convert", "convert a rig between glb/gltf, USD, an OBJ folder and .npz; rename targets"),
    "eval": ("eval", "bake weight curves (CSV or glb animation) into a glb, .npz frames or OBJs"),
    "render": ("render", "render a still or a contact sheet of frames to PNG"),
    "solve": ("solve", "solve for the weights that reproduce captured meshes (3D frames or markers)"),
    "solve-landmarks": ("solve", "solve weights and head pose from 2D landmarks through a camera"),
    "select": ("select", "select the few base expressions that reconstruct all the others (paper 003)"),
    "personalize": ("personalize", "learn a person's own rig from a capture session (frames + coefficients)"),
    "capture": ("capture", "drive a rig from a webcam, a video or images (landmarks -> weights, paper 004)"),
    "record": ("record", "receive a VMC or Live Link Face stream into a take (.csv, .npz, .glb, USD)"),
    "play": ("play", "send a take out live as VMC or Live Link Face, in real time (once or looped)"),
    "transfer": ("transfer", "transfer a rig's deformations onto a new character's neutral (any topology)"),
    "rig-from-examples": ("rig_from_examples", "a person's whole rig from a generic rig, their neutral and a few example scans"),
    "retarget": ("retarget", "retarget weight curves onto another rig: by name, a learned map, under its limits"),
    "analyze": ("analyze", "analyze a rig: coherence, blendshape vs PCA sparsity, face norms, compression curves"),
    "discover": ("discover", "discover a rig's targets from a mesh sequence (sparse localized components, SPLOCS)"),
    "jaw": ("jaw", "let a target's weight turn a joint of a glb (a hybrid jaw: skinning beside the blendshapes)"),
    "compress": ("compress", "compress a rig's targets (sparse, PCA or low-rank blocks) under an error tolerance"),
    "simplify": ("simplify", "simplify dense weight curves into few keys (dynamic programming, spline or linear)"),
    "view": ("view", "pose, pin, play and compare rigs in the browser (a local web server)"),
    "batch": ("batch", "run solve, personalize, eval or transfer over many takes on Dask (a manifest)"),
    "corrective": ("corrective", "add a pose-space (RBF) corrective from a sculpt, or bake correctives into combination shapes"),
    "demo": ("demo", "run the main job on the embedded sample rig and performance"),
}
