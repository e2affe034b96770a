"""Run a benchmark scenario dict (bench/cases.py) in MoorDyn-C (PyPI `moordyn`, lumped mass, explicit).

Translation of our inputs to MoorDyn's:
  - one line, AttachA (node 0) = our bottom end, AttachB (node N) = our top end;
  - tangential drag: MoorDyn's CdAx is on pi*d, ours on d, so CdAx = cd_tangential / pi;
  - towed body / end weight -> a Free point with mass, displaced volume from the wet weight, CdA and
    Ca = added_mass / (rho V); a prescribed top -> a Coupled point driven from Python every coupling step;
  - uniform current -> external water kinematics (WaveKin 1), switched on at t = 0 after MoorDyn's own
    static initial condition (so the cable starts hanging at rest, like ours);
  - no seabed (water depth 1e4 m); internal damping BA = -zeta (fraction of critical per segment);
  - the time step dtM is always given explicitly (MoorDyn's default diverged on the towed case).
Top tension is rebuilt from the top segment's tension EA*(stretch - 1) (plus its internal damping
BA*strain rate), not from MoorDyn's end-node force, which includes the node's lumped half-segment loads.
"""
import contextlib
import math
import os
import tempfile
import time

import numpy as np

import moordyn

from cases import peer_inputs, point_rows, top_motion

DEFAULT_ZETA = 0.8          # MoorDyn internal damping, fraction of critical per segment
DEFAULT_SCHEME = "RK2"      # MoorDyn's default explicit integrator


@contextlib.contextmanager
def _quiet():
    """Silence MoorDyn's C-level stdout/stderr chatter."""
    with open(os.devnull, "w") as dn:
        saved = [os.dup(1), os.dup(2)]
        os.dup2(dn.fileno(), 1)
        os.dup2(dn.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)


def deck(scenario, segments, dt, scheme=DEFAULT_SCHEME, zeta=DEFAULT_ZETA):
    """MoorDyn v2 input-file text for the scenario with `segments` segments and time step dt (s)."""
    env = scenario.get("environment", {})
    inp = peer_inputs(scenario)
    rho, g, d, m_l, cdt, p_top = inp["rho"], inp["g"], inp["d"], inp["m_l"], inp["cdt"], inp["p_top"]
    c = scenario["cable"]
    top = scenario["top"]
    points = [inp["bottom"]]
    if top["type"] not in ("fixed", "prescribed"):
        raise ValueError(f"top.type {top['type']!r} not translated to MoorDyn")
    points.append(("Fixed" if top["type"] == "fixed" else "Coupled", p_top, 0.0, 0.0, 0.0, 0.0))
    current = np.array(env.get("current", [0.0, 0.0, 0.0]), float)
    if env.get("current_profile"):
        raise ValueError("environment.current_profile not translated to MoorDyn")
    lines = [
        "--------------------- MoorDyn Input File ------------------------------------",
        f"cable-sim benchmark: {scenario.get('name', '')}",
        "---------------------- LINE TYPES -----------------------------------",
        "TypeName Diam Mass/m EA BA/-zeta EI Cd Ca CdAx CaAx",
        "(name) (m) (kg/m) (N) (N-s/-) (N-m^2) (-) (-) (-) (-)",
        f"cable {d!r} {m_l!r} {float(c['EA'])!r} {-zeta!r} {float(c.get('EI', 0.0))!r} "
        f"{float(c.get('cd_normal', 1.2))!r} {float(c.get('ca_normal', 1.0))!r} {cdt!r} "
        f"{float(c.get('ca_tangential', 0.0))!r}",
        "---------------------- POINTS ---------------------------------------",
        "ID Attachment X Y Z Mass Volume CdA Ca",
        "(#) (word) (m) (m) (m) (kg) (m^3) (m^2) (-)",
    ]
    lines += point_rows(points)
    lines += [
        "---------------------- LINES ----------------------------------------",
        "ID LineType AttachA AttachB UnstrLen NumSegs LineOutputs",
        "(#) (name) (#) (#) (m) (-) (-)",
        f"1 cable 1 2 {float(c['length'])!r} {int(segments)} -",
        "---------------------- OPTIONS --------------------------------------",
        f"{float(dt)!r} dtM", f"{g!r} g", f"{rho!r} rho", "10000 WtrDpth",
        f"{1 if np.any(current) else 0} WaveKin",
        "1.0 dtIC", "300 TmaxIC", "1e-5 threshIC", "0 writeLog", "1 disableOutput", "1 disableOutTime",
        f"{scheme} tScheme",
        "------------------------- need this line ------------------------------",
    ]
    return "\n".join(lines) + "\n"


def run(scenario, segments, dt, scheme=DEFAULT_SCHEME, zeta=DEFAULT_ZETA, duration=None,
        coupling_dt=None):
    """Run the scenario in MoorDyn; returns a dict with time (s), tension_top (N), body_depth (m or None),
    wall and cpu (s, time stepping only, excluding MoorDyn's initial-condition solve; cpu = process
    time), init_wall (s), and diverged (False or the error text)."""
    duration = float(duration or scenario["solver"]["duration"])
    out_dt = float(scenario["solver"].get("output_interval", 0.1))
    dtc = float(coupling_dt or out_dt)
    nsteps = int(round(duration / dtc))
    c = scenario["cable"]
    l_seg = float(c["length"]) / segments
    ea = float(c["EA"])
    d = float(c["diameter"])
    m_l = float(c["mass_per_length"]) if "mass_per_length" in c else float(c["density"]) * math.pi * d * d / 4
    ba = zeta * l_seg * math.sqrt(ea * m_l)   # MoorDyn's BA for a negative BA/-zeta input
    prescribed = scenario["top"]["type"] == "prescribed"
    has_body = scenario["bottom"]["type"] == "body"
    current = np.array(scenario.get("environment", {}).get("current", [0.0, 0.0, 0.0]), float)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "lines.txt")
        with open(path, "w") as f:
            f.write(deck(scenario, segments, dt, scheme, zeta))
        with _quiet():
            sys_ = moordyn.Create(path)
            x0 = list(top_motion(scenario, 0.0)) if prescribed else []
            t0 = time.perf_counter()
            moordyn.Init(sys_, x0, [0.0] * len(x0))
            init_wall = time.perf_counter() - t0
        line = moordyn.GetLine(sys_, 1)
        body = moordyn.GetPoint(sys_, 1)
        n = moordyn.GetLineN(line)
        u = a = None
        if np.any(current):
            moordyn.ExternalWaveKinInit(sys_)
            npts = len(moordyn.ExternalWaveKinGetCoordinates(sys_))
            u, a = [list(current)] * npts, [[0.0, 0.0, 0.0]] * npts
        times, tens, node, depth = [0.0], [], [], []

        def record():
            r1 = np.array(moordyn.GetLineNodePos(line, n))
            r0 = np.array(moordyn.GetLineNodePos(line, n - 1))
            v1 = np.array(moordyn.GetLineNodeVel(line, n))
            v0 = np.array(moordyn.GetLineNodeVel(line, n - 1))
            seg = r1 - r0
            ln = np.linalg.norm(seg)
            strain_rate = float(np.dot(seg, v1 - v0)) / (ln * l_seg)
            tens.append(max(ea * (ln / l_seg - 1.0), 0.0) + ba * strain_rate)
            node.append(float(np.linalg.norm(moordyn.GetLineNodeForce(line, n))))
            depth.append(-moordyn.GetPointPos(body)[2] if has_body else np.nan)

        record()
        diverged = False
        t = 0.0
        xa = top_motion(scenario, 0.0)
        start, cpu_start = time.perf_counter(), time.process_time()
        try:
            with _quiet():
                for k in range(nsteps):
                    t_next = (k + 1) * dtc
                    if u is not None:
                        moordyn.ExternalWaveKinSet(sys_, u, a, t)
                    if prescribed:
                        xb = top_motion(scenario, t_next)
                        moordyn.Step(sys_, list(xa), list((xb - xa) / dtc), t, dtc)
                        xa = xb
                    else:
                        moordyn.Step(sys_, [], [], t, dtc)
                    t = t_next
                    times.append(t)
                    record()
                    if not math.isfinite(tens[-1]):
                        raise RuntimeError("non-finite tension")
        except RuntimeError as e:
            diverged = str(e) or "MoorDyn error"
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        with _quiet():
            moordyn.Close(sys_)
    m = min(len(times), len(tens))
    return {"time": np.array(times[:m]), "tension_top": np.array(tens[:m]),
            "tension_top_node": np.array(node[:m]),
            "body_depth": np.array(depth[:m]) if has_body else None, "wall": wall, "cpu": cpu,
            "init_wall": init_wall, "diverged": diverged, "segments": segments, "dt": dt,
            "scheme": scheme, "duration": t}
