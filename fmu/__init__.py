"""FMI 2.0 co-simulation FMU of the cable model (pythonfmu): ``build_fmu`` makes ``CableTow.fmu``.

See docs/fmu.md for the variables, their units and how to run the FMU in fmpy, libcosim and C hosts.
"""
from .build import build_fmu, build_ship_fmu

__all__ = ["build_fmu", "build_ship_fmu"]
