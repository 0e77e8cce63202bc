"""SWA-PF: the semantic-weighted 4-DoF particle filter for a UAV on a semantic satellite map.

After Yuan et al. 2025 ("SWA-PF: Semantic-Weighted Adaptive Particle Filter for Memory-Efficient
4-DoF UAV Localization in GNSS-Denied Environments") and its published code, re-built vectorized:
per-class distance maps computed once per map, K stratified pixel samples per frame projected
through each particle's pose, a centre-weighted, per-class-weighted distance cost, log-domain
weights.
"""

from localize.swapf.distance_map import DistanceMap
from localize.swapf.observation import ObservationConfig, SemanticObservation, make_observation
from localize.swapf.sensor import SemanticSensorConfig, SemanticSensorModel

__all__ = [
    "DistanceMap",
    "ObservationConfig",
    "SemanticObservation",
    "make_observation",
    "SemanticSensorConfig",
    "SemanticSensorModel",
]
