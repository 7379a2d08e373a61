"""The paper's baselines, each on the same inputs as the Greedy Box Seeker.

One module per baseline ("Baselines Design" in the paper):

- `fnp.baselines.cluster`: Baseline III, Top-down Clustering (frustum DBSCAN), `cluster_seek`.
"""

from fnp.baselines.cluster import ClusterConfig, cluster_seek, fit_box, ground_plane_ransac

__all__ = ["ClusterConfig", "cluster_seek", "fit_box", "ground_plane_ransac"]
