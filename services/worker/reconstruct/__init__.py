"""Photo + annotations + blank → a watertight key mesh (the paper's section II, one stage per module).

Stages, each a pure function on numpy arrays usable on its own:
``photo`` (decode, refuse bad uploads) → ``homography`` (T from the corners, eqs 1–5) →
``rectify`` (the photo in the blade frame) → ``curves`` (clicks → mm → 0.02 mm grid, eqs 6–9) →
``sections`` (the point cloud, eqs 10a–10l) → ``mesh`` (watertight key, analytic volume) →
``overlay`` (what was clicked, drawn on the photo). ``pipeline`` runs them and writes the outputs.
"""

from services.worker.reconstruct.photo import load_photo
from services.worker.reconstruct.pipeline import (
    Reconstruction,
    ReconstructOptions,
    reconstruct,
    reconstruct_to_dir,
)

__all__ = ["Reconstruction", "ReconstructOptions", "load_photo", "reconstruct", "reconstruct_to_dir"]
