"""The LTI plant: exact discretisation, process disturbances, output noise."""

# One path per module: this folder is the package fdo.plant (pyproject.toml's package-dir),
# never a top-level "plant" imported from a checkout's root as a second copy.
if __name__ != "fdo.plant":
    raise ImportError(f"import fdo.plant, not {__name__} (the folder is a part of the package fdo)")

from fdo.plant.dynamics import Disturbance, OutputNoiseStream, Plant, Sensors, zoh

__all__ = ["Disturbance", "OutputNoiseStream", "Plant", "Sensors", "zoh"]
