"""Waypoint planning (pure: numpy only): A* on an inflated occupancy grid, see ``astar``."""

from service.planning.astar import plan_path

__all__ = ["plan_path"]
