"""Aiding sources of the filter: the `Measurement` protocol (`torchins.aiding.base`) and its implementations."""
from .base import (
    NAV,
    Measurement,
    MeasurementPlan,
    Outage,
    Reference,
    check_distinct_names,
    integer_ratio,
    positive,
    validated_outages,
)
from .config import aiding_from_config
from .gnss import GNSS, as_gnss
from .grid import GridMeasurement
from .heading import Heading, wrap_angle
from .vehicle import NonHolonomic, Odometer, ZeroVelocity, body_velocity

__all__ = ["GNSS", "NAV", "GridMeasurement", "Heading", "Measurement", "MeasurementPlan", "NonHolonomic",
           "Odometer", "Outage", "Reference", "ZeroVelocity", "aiding_from_config", "as_gnss", "body_velocity",
           "check_distinct_names", "integer_ratio", "positive", "validated_outages", "wrap_angle"]
