"""Part segmentation of meshes with ``torchcotan.nn.DiffusionNet``, on torchcotan's public API.

Two commands::

    python -m torchcotan.examples.segment train MESH_DIR --labels labels.csv --seg SEG_DIR --out model.pt
    python -m torchcotan.examples.segment evaluate MESH_DIR --labels labels.csv --seg SEG_DIR --model model.pt

The data: a labels CSV (``file,category``), and in SEG_DIR one ``<stem>.seg`` per mesh (a 0-based
part id per face, in face order) and ``parts.csv`` (``category,part,name``), the layout of the
Labeled PSB labels for SHREC 2007 in ``../shared/data/psb_seg``. Tetrahedral volumes work the
same way with a part id per tet, in tet order (``torchcotan.examples.volumes tetrahedralize
--seg`` writes them): below, "face" is a simplex of the mesh and "area" its n-volume (the volume
of a tet), and ``outputs_at="faces"`` gives one output per simplex.

1. ``preprocess``: each mesh keeps every face as given and gets the robust operators
   (``--no-robust``: it is cleaned instead, repeated faces, needles and tiny fins dropped, and
   dropped faces take the prediction of the nearest kept face), is centred and scaled to unit
   area; its
   ``Operators`` (with the gradient operator) come from ``torchcotan.compute_operators`` through
   the user cache; the features per vertex are log HKS at fixed times, log WKS, two rigid-motion
   invariant extrinsic features and local shape features (``shape``: the principal axes of the
   mesh within four radii; ``--no-shape`` leaves them out): nothing depends on the mesh's
   orientation or position.
2. ``model``: ``PartSegmenter``, one DiffusionNet trunk (``outputs_at="faces"``, spatial gradient
   features) whose outputs hold the parts of every category; a mesh uses its category's slice.
3. ``training``: Adam with cosine decay on packed batches; the loss is the area-weighted cross
   entropy of every mesh's faces, the score the benchmark's (area-weighted accuracy). Every
   training mesh is also prepared ``augment`` times stretched along random orthogonal axes
   (``augment.random_stretch``; the inputs being invariant to rigid motions, a stretch is what
   shows the network new shapes), and each epoch takes one of its versions at random; all of
   them are held in memory (``augment + 1`` times the operators of the training meshes).
4. ``evaluation``: area-weighted per-face accuracy of the meshes not used for training
   (recognised by content), per category and their mean.
"""

from .config import SegConfig
from .data import read_face_labels, read_parts
from .evaluation import SegEvalResult, area_accuracy, evaluate
from .model import PartSegmenter
from .training import fit, load_model, predict_faces, train

__all__ = [
    "PartSegmenter",
    "SegConfig",
    "SegEvalResult",
    "area_accuracy",
    "evaluate",
    "fit",
    "load_model",
    "predict_faces",
    "read_face_labels",
    "read_parts",
    "train",
]
