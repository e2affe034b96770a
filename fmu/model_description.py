"""Post-build patch of a pythonfmu modelDescription.xml: what pythonfmu cannot write itself.

Adds unit definitions (SI base-unit exponents, display units kn and kN), a unit, display unit and
min/max on each Real, min/max on Integers, a complete ``ModelStructure`` (outputs with no direct
feed-through, ``InitialUnknowns`` depending on the parameters), a ``DefaultExperiment``, the
co-simulation capability flags and a fresh GUID.
"""
import uuid
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Mapping, Optional
from xml.dom.minidom import parseString

# unit -> SI base-unit exponents (kg, m, s); display units: name -> factor (display = factor * value)
UNITS = {
    "1": ({}, {}),
    "m": ({"m": 1}, {}),
    "s": ({"s": 1}, {}),
    "kg": ({"kg": 1}, {}),
    "m2": ({"m": 2}, {}),
    "m/s": ({"m": 1, "s": -1}, {"kn": 3600.0 / 1852.0}),
    "m/s2": ({"m": 1, "s": -2}, {}),
    "kg/m": ({"kg": 1, "m": -1}, {}),
    "kg/m3": ({"kg": 1, "m": -3}, {}),
    "N": ({"kg": 1, "m": 1, "s": -2}, {"kN": 1e-3}),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, {}),
    "N.m2": ({"kg": 1, "m": 3, "s": -2}, {}),
    "N.s2/m2": ({"kg": 1, "m": -1}, {}),
}


@dataclass(frozen=True)
class VariableInfo:
    """What the patch writes on one variable: SI unit, optional display unit and inclusive range."""
    unit: str = ""
    display_unit: Optional[str] = None
    min: Optional[float] = None
    max: Optional[float] = None


CO_SIMULATION_FLAGS = {
    "needsExecutionTool": "false",
    "canHandleVariableCommunicationStepSize": "true",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canRunAsynchronuously": "false",
    "maxOutputDerivativeOrder": "0",
}


def _number(value: float) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def patch_model_description(xml: bytes, variables: Mapping[str, VariableInfo], *,
                            start_time: float, stop_time: float, step_size: float,
                            can_handle_state: bool, can_interpolate_inputs: bool = False,
                            description: Optional[str] = None) -> bytes:
    """Return the patched modelDescription.xml.

    ``variables`` maps variable names to their units/ranges (names not listed get none);
    ``start_time``, ``stop_time``, ``step_size`` (s) form the DefaultExperiment; ``can_handle_state``
    sets canGetAndSetFMUstate and canSerializeFMUstate, ``can_interpolate_inputs`` canInterpolateInputs
    (first input derivatives through fmi2SetRealInputDerivatives; no output derivatives:
    maxOutputDerivativeOrder stays 0). Raises ValueError on an unknown unit.
    """
    root = ET.fromstring(xml)
    root.set("guid", "{" + str(uuid.uuid4()) + "}")
    if description:
        root.set("description", description)

    cosim = root.find("CoSimulation")
    for key, value in CO_SIMULATION_FLAGS.items():
        cosim.set(key, value)
    flag = "true" if can_handle_state else "false"
    cosim.set("canGetAndSetFMUstate", flag)
    cosim.set("canSerializeFMUstate", flag)
    cosim.set("canInterpolateInputs", "true" if can_interpolate_inputs else "false")

    for old in root.findall("UnitDefinitions") + root.findall("DefaultExperiment") + root.findall("ModelStructure"):
        root.remove(old)

    model_variables = root.find("ModelVariables")
    used_units = set()
    outputs, parameters = [], []
    for index, sv in enumerate(model_variables.findall("ScalarVariable"), start=1):
        info = variables.get(sv.get("name"), VariableInfo())
        causality = sv.get("causality", "local")
        if causality == "output":
            outputs.append(index)
        elif causality == "parameter":
            parameters.append(index)
        type_node = sv[0]
        if type_node.tag == "Real" and info.unit:
            if info.unit not in UNITS:
                raise ValueError(f"variable {sv.get('name')}: unit {info.unit!r} has no definition")
            if info.display_unit and info.display_unit not in UNITS[info.unit][1]:
                raise ValueError(f"variable {sv.get('name')}: no display unit {info.display_unit!r}")
            type_node.set("unit", info.unit)
            used_units.add(info.unit)
            if info.display_unit:
                type_node.set("displayUnit", info.display_unit)
        if type_node.tag in ("Real", "Integer"):
            for attr in ("min", "max"):
                value = getattr(info, attr)
                if value is not None:
                    type_node.set(attr, _number(value))

    unit_defs = ET.Element("UnitDefinitions")
    for name in sorted(used_units):
        exponents, displays = UNITS[name]
        unit = ET.SubElement(unit_defs, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in exponents.items()})
        for display, factor in displays.items():
            ET.SubElement(unit, "DisplayUnit", name=display, factor=repr(factor))
    children = list(root)
    root.insert(children.index(cosim) + 1, unit_defs)

    experiment = ET.Element("DefaultExperiment", startTime=repr(float(start_time)),
                            stopTime=repr(float(stop_time)), stepSize=repr(float(step_size)))
    root.insert(list(root).index(model_variables), experiment)

    structure = ET.SubElement(root, "ModelStructure")
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for index in outputs:
            ET.SubElement(node, "Unknown", index=str(index), dependencies="")
        node = ET.SubElement(structure, "InitialUnknowns")
        for index in outputs:
            ET.SubElement(node, "Unknown", index=str(index), dependencies=" ".join(map(str, parameters)))

    text = parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")
    return b"\n".join(line for line in text.splitlines() if line.strip())
