"""Analyses behind the paper's motivation figures: speed impact on the timetable, and the monolithic
policy's action distribution."""

from sb3_flatland.analysis.actions import ActionDistribution, collect_action_distribution
from sb3_flatland.analysis.speed import SpeedImpact, active_counts, operational_window, speed_impact

__all__ = [
    "ActionDistribution",
    "SpeedImpact",
    "active_counts",
    "collect_action_distribution",
    "operational_window",
    "speed_impact",
]
