"""The LTI plant: exact discretisation, process disturbances, output noise."""

from fdo.plant.dynamics import Disturbance, OutputNoise, Plant, Sensors

__all__ = ["Disturbance", "OutputNoise", "Plant", "Sensors"]
