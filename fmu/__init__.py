"""FMI 2.0 co-simulation FMU of the cable model (pythonfmu): ``build_fmu`` makes ``CableTow.fmu``.

See docs/fmu.md for the variables, their units and how to run the FMU in fmpy, libcosim and C hosts.
``build_fmu`` and ``build_ship_fmu`` (from ``fmu.build``) are imported on first use, so that
``python -m fmu.build`` runs without importing the module twice.
"""
__all__ = ["build_fmu", "build_ship_fmu"]


def __getattr__(name):
    if name in __all__:
        from . import build
        return getattr(build, name)
    raise AttributeError(f"module 'fmu' has no attribute {name!r}")
