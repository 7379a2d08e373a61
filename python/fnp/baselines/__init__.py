"""The paper's baselines, each on the same inputs as the Greedy Box Seeker.

One module per baseline ("Baselines Design" in the paper):

- `fnp.baselines.cluster`: Baseline III, Top-down Clustering (frustum DBSCAN), `cluster_seek`.
- `fnp.baselines.fgr`: Baseline IV, bottom-up FGR (Wei et al., ICRA 2021), `fgr_seek`.
- `fnp.baselines.topdown`: Baselines I and II, Top-down Projection and Top-down Self-train
  (a base-only detector's proposals named by a vision-language model; ``fnp train
  --method topdown|topdown-selftrain``). Imported on its own (``import
  fnp.baselines.topdown``); it needs torch and transformers only when it runs.
"""

from fnp.baselines.cluster import ClusterConfig, cluster_seek, fit_box, ground_plane_ransac
from fnp.baselines.fgr import FGR_REASONS, FGRConfig, fgr_seek

__all__ = [
    "FGR_REASONS",
    "ClusterConfig",
    "FGRConfig",
    "cluster_seek",
    "fgr_seek",
    "fit_box",
    "ground_plane_ransac",
]
