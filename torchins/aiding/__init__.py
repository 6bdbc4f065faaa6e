"""Aiding sources of the filter: the `Measurement` protocol (`torchins.aiding.base`) and its implementations."""
from .base import NAV, Measurement, MeasurementPlan, Outage, Reference, integer_ratio, positive, validated_outages
from .gnss import GNSS, as_gnss

__all__ = ["GNSS", "NAV", "Measurement", "MeasurementPlan", "Outage", "Reference", "as_gnss", "integer_ratio",
           "positive", "validated_outages"]
