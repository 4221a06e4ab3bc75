"""Mission files: the schema (``spec``), typed field readers (``fields``) and the parser (``parse``).

``from swarm_mav.mission import load_mission, Mission`` is the public interface."""

from __future__ import annotations

from swarm_mav.mission.parse import TOP_LEVEL, load_mission, parse_mission, parse_mission_text
from swarm_mav.mission.spec import (
                                    ASSIGN_METHODS,
                                    CMAC,
                                    FILTER_TYPES,
                                    FORMATION_TYPES,
                                    OBSERVER_TYPES,
                                    REFERENCE_TYPES,
                                    SCHEMA_VERSION,
                                    SHAPE_PARAMS,
                                    TOPOLOGIES,
                                    ControllerSpec,
                                    FilterSpec,
                                    FormationKey,
                                    FormationSpec,
                                    GeoPoint,
                                    GraphSpec,
                                    LinkSpec,
                                    Mission,
                                    ObserverSpec,
                                    ReferenceSegment,
                                    ReferenceSpec,
                                    SafetySpec,
                                    SetpointSpec,
                                    ShapeSpec,
                                    VehiclesSpec,
)

__all__ = [
    "ASSIGN_METHODS", "CMAC", "FILTER_TYPES", "FilterSpec",
    "FORMATION_TYPES", "OBSERVER_TYPES", "REFERENCE_TYPES", "SCHEMA_VERSION", "SHAPE_PARAMS", "TOPOLOGIES",
    "TOP_LEVEL", "ControllerSpec", "FormationKey", "FormationSpec", "GeoPoint", "GraphSpec", "LinkSpec", "Mission",
    "ObserverSpec", "ReferenceSegment", "ReferenceSpec", "SafetySpec", "SetpointSpec", "ShapeSpec", "VehiclesSpec",
    "load_mission", "parse_mission", "parse_mission_text",
]
