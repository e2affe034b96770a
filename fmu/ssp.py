"""SSP (System Structure and Parameterization 1.0) package of the ship + cable example.

``build_ssp(out_dir)`` writes ``out_dir/CableTowShip.ssp``: a zip with ``SystemStructure.ssd`` and the two
FMUs in ``resources/`` (``CableTow.fmu``, ``ShipSurge.fmu``, built unless given). The system is the coupling of
``fmu/cosim_example.py``: ``ship.velocity_x -> cable ship.velocity_x`` and ``cable.force_x -> ship
tow_force_x``; the parameters (and a constant winch payout rate, an input's initial value) are one parameter
set bound in the SSD. A time-varying payout needs a master (``fmu.cosim_example``) or a libcosim scenario.

Command line: ``python -m fmu.ssp [--out DIR] [--payout-rate M_S]``. Run it with OSP libcosim:
``CosimExecution.from_ssp_file("CableTowShip.ssp", step_size=...)``.
"""
import argparse
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSP_NAME = "CableTowShip.ssp"
# (start element, start connector, end element, end connector)
CONNECTIONS = [("ship", "velocity_x", "cable", "ship.velocity_x"), ("cable", "cable.force_x", "ship", "tow_force_x")]
DEFAULT_CABLE = {"cable.elements": 6}
DEFAULT_SHIP = {"initial_velocity": 0.0}


def _connectors(parent, fmu: Path, names):
    """<ssd:Connectors> for ``names`` with kind and type from the FMU's modelDescription.xml."""
    from fmpy import read_model_description

    variables = {v.name: v for v in read_model_description(str(fmu)).modelVariables}
    node = ET.SubElement(parent, f"{{{SSD}}}Connectors")
    for name in names:
        var = variables[name]
        connector = ET.SubElement(node, f"{{{SSD}}}Connector", name=name, kind=var.causality)
        ET.SubElement(connector, f"{{{SSC}}}{var.type}")
    return variables


def _parameters(parent, variables, values: dict, set_name: str):
    """An inline <ssd:ParameterBindings> with one parameter set of ``values`` (typed from the FMU)."""
    bindings = ET.SubElement(parent, f"{{{SSD}}}ParameterBindings")
    pvalues = ET.SubElement(ET.SubElement(bindings, f"{{{SSD}}}ParameterBinding"), f"{{{SSD}}}ParameterValues")
    pset = ET.SubElement(pvalues, f"{{{SSV}}}ParameterSet", version="1.0", name=set_name)
    params = ET.SubElement(pset, f"{{{SSV}}}Parameters")
    for name, value in values.items():
        kind = variables[name].type
        text = value if kind == "String" else repr(int(value)) if kind == "Integer" else repr(float(value))
        ET.SubElement(ET.SubElement(params, f"{{{SSV}}}Parameter", name=name), f"{{{SSV}}}{kind}", value=text)


def system_structure(cable_fmu: Path, ship_fmu: Path, cable: dict, ship: dict, start_time: float = 0.0,
                     stop_time: float = 700.0, set_name: str = "initial", proxy: bool = False) -> bytes:
    """The SystemStructure.ssd text (the FMUs are referenced as resources/<file name>; with ``proxy``
    as ``proxyfmu://localhost?file=resources/<file name>``, which ecos runs each in a process of its own)."""
    for prefix, uri in (("ssd", SSD), ("ssc", SSC), ("ssv", SSV)):
        ET.register_namespace(prefix, uri)
    root = ET.Element(f"{{{SSD}}}SystemStructureDescription", name="CableTowShip", version="1.0")
    system = ET.SubElement(root, f"{{{SSD}}}System", name="towing",
                           description="ShipSurge towing CableTow: ship velocity to the tow point, tow force back")
    elements = ET.SubElement(system, f"{{{SSD}}}Elements")
    for name, fmu, values in (("cable", cable_fmu, cable), ("ship", ship_fmu, ship)):
        source = f"resources/{fmu.name}"
        component = ET.SubElement(elements, f"{{{SSD}}}Component", name=name,
                                  source=f"proxyfmu://localhost?file={source}" if proxy else source,
                                  type="application/x-fmu-sharedlibrary")
        names = [c[1] for c in CONNECTIONS if c[0] == name] + [c[3] for c in CONNECTIONS if c[2] == name]
        variables = _connectors(component, fmu, names)
        if values:
            _parameters(component, variables, values, set_name)
    connections = ET.SubElement(system, f"{{{SSD}}}Connections")
    for a, ac, b, bc in CONNECTIONS:
        ET.SubElement(connections, f"{{{SSD}}}Connection", startElement=a, startConnector=ac, endElement=b,
                      endConnector=bc)
    ET.SubElement(root, f"{{{SSD}}}DefaultExperiment", startTime=repr(float(start_time)),
                  stopTime=repr(float(stop_time)))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_ssp(out_dir=".", cable_fmu=None, ship_fmu=None, cable: dict | None = None, ship: dict | None = None,
              payout_rate: float = 0.0, stop_time: float = 700.0, proxy: bool = False) -> Path:
    """Write ``out_dir/CableTowShip.ssp``; returns its path. ``cable``/``ship``: parameter values by FMU
    variable name; ``payout_rate`` (m/s) is the winch input's initial value, held for the whole run.
    ``proxy``: ecos's out-of-process ``proxyfmu://`` sources (libcosim does not read them)."""
    from .build import build_fmu, build_ship_fmu

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cable = {**DEFAULT_CABLE, **(cable or {}), "winch.payout_rate": payout_rate}
    ship = {**DEFAULT_SHIP, **(ship or {})}
    with tempfile.TemporaryDirectory(prefix="cabletow_ssp_") as tmp:
        cable_fmu = Path(cable_fmu) if cable_fmu else build_fmu(out_dir=tmp)
        ship_fmu = Path(ship_fmu) if ship_fmu else build_ship_fmu(out_dir=tmp)
        ssd = system_structure(cable_fmu, ship_fmu, cable, ship, stop_time=stop_time, proxy=proxy)
        target = out_dir / SSP_NAME
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("SystemStructure.ssd", ssd)
            zf.write(cable_fmu, f"resources/{cable_fmu.name}")
            zf.write(ship_fmu, f"resources/{ship_fmu.name}")
    return target


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fmu.ssp", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=".", help="output folder (default: .)")
    parser.add_argument("--payout-rate", type=float, default=0.0, help="constant winch payout rate, m/s")
    parser.add_argument("--proxy", action="store_true", help="ecos proxyfmu:// sources (out of process)")
    args = parser.parse_args(argv)
    print(build_ssp(args.out, payout_rate=args.payout_rate, proxy=args.proxy))
    return 0


if __name__ == "__main__":
    sys.exit(main())
