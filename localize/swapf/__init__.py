"""SWA-PF: the semantic-weighted 4-DoF particle filter for a UAV on a semantic satellite map.

After Yuan et al. 2025 ("SWA-PF: Semantic-Weighted Adaptive Particle Filter for Memory-Efficient
4-DoF UAV Localization in GNSS-Denied Environments") and its published code, re-built vectorized:
per-class distance maps computed once per map, K stratified pixel samples per frame projected
through each particle's pose, a centre-weighted, per-class-weighted distance cost, log-domain
weights.

``localize_flight`` runs a whole flight, ``OnlineLocalizer`` the same one frame at a time (a live
stream); ``LocalizeConfig`` holds every setting (``configs/localize/*.yaml``).
"""

from localize.swapf.config import LocalizeConfig
from localize.swapf.distance_map import DistanceMap
from localize.swapf.localizer import FramePose, LocalizationResult, Localizer, OnlineLocalizer, localize_flight
from localize.swapf.observation import ObservationConfig, SemanticObservation, make_observation
from localize.swapf.sensor import SemanticSensorConfig, SemanticSensorModel

__all__ = [
    "LocalizeConfig",
    "localize_flight",
    "OnlineLocalizer",
    "FramePose",
    "Localizer",
    "LocalizationResult",
    "DistanceMap",
    "ObservationConfig",
    "SemanticObservation",
    "make_observation",
    "SemanticSensorConfig",
    "SemanticSensorModel",
]
