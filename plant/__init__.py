"""The LTI plant: exact discretisation, process disturbances, output noise."""

from fdo.plant.dynamics import Disturbance, OutputNoiseStream, Plant, Sensors

__all__ = ["Disturbance", "OutputNoiseStream", "Plant", "Sensors"]
