"""Geometrically exact planar rod model of a strip with embedded particles; see
:mod:`magflex.mechanics.rod.model`."""
from .model import BCS, LOCAL_LIMIT, RodModel

__all__ = ["RodModel", "BCS", "LOCAL_LIMIT"]
