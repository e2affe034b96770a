"""Side-by-side speed benchmark: cable_core (implicit and RK4) vs MoorDyn and CableDyn, at equal (1 %) accuracy.

For every case (bench/cases.py) and code:
  1. a converged reference run of that code (fine mesh, small step);
  2. a scan of element counts upward; at each count the largest step of the code's ladder that stays
     finite, then smaller steps while the step still changes the answer; the first count whose
     figures of merit are within 1 % of the reference is that code's cheapest setting, for two
     criteria: "settled" (top tension and body depth at the end of the run; mooring: top-tension
     extremes over the last two periods) and "history" (the whole time history of the same outputs
     within 1 % of its peak value, bench/cases.py);
  3. wall-clock seconds per simulated second of that setting (time stepping only), the ratio
     ours / MoorDyn, and the accuracy reached.
Our error-controlled steps (engine ours-adaptive, solver.tolerance) are searched the same way over a
ladder of tolerances with the implicit ladder's longest step (1 s) as solver.dt (bench/engines.py).
On the towed 1.543 m/s case also issue 10's shipped-settings figure (shipped_row): our core at the
settings of scenarios/paper_release_1p543.toml (24 elements at 120 m, 0.05 s) against MoorDyn at 20
segments, each at 0.1 % of its own reference. Then the cost vs element count (10, 20, 40, 80) on the
towed case, and the difference between the codes' converged answers (an independent check of the
physics). A case CableDyn cannot model (the flume's current switched on after a still-water start) is
listed as such (bench/cabledyn_model.py).

Prints tables and writes results/bench/benchmark.json. Nothing is asserted.
Usage: python bench/run_benchmark.py [--quick] [--cases towed,flume,mooring] [--engines ...] [--out F]
       python bench/run_benchmark.py --tables A.json B.json     (print the tables of saved runs)
"""
import argparse
import json
import os
import platform
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")     # one core for both codes

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import cases as cases_mod  # noqa: E402
import engines  # noqa: E402

TOL = 0.01
CRITERIA = ("settled", "history")
ELEMENTS = (2, 3, 4, 5, 7, 10, 14, 20, 28, 40, 56, 80)
SCALING_ELEMENTS = (10, 20, 40, 80)
RETIME_RUNS, RETIME_BUDGET = 5, 3.0   # re-runs of each winning setting, and their CPU budget (s)
PEERS = ("moordyn", "cabledyn")       # the other codes our core is compared with
# issue 10's shipped-settings figure (shipped_row): the towed 1.543 m/s case at this scenario's settings,
# within SHIPPED_TOL (relative) of each code's reference, against MoorDyn at SHIPPED_PEER_N segments
SHIPPED_SCENARIO = os.path.join(engines.ROOT, "scenarios", "paper_release_1p543.toml")
# (and, where that cannot reach it, at the first of SHIPPED_PEER_MORE that does)
SHIPPED_CASE, SHIPPED_TOL, SHIPPED_PEER_N, SHIPPED_PEER_MORE = "towed 1.543 m/s", 1e-3, 20, (28, 40, 56)


def reference_settings(engine, case, quick):
    """(engine, n, dt) of the converged reference run `engine` is measured against: MoorDyn's and
    CableDyn's own fine runs; for both of our integrators one implicit run of our model
    (case["ours_reference"])."""
    n = 40 if quick else 80
    if engine == "moordyn":
        return "moordyn", n, 0.35 * engines.axial_wave_time(case["scenario"], n)
    if engine == "cabledyn":
        return "cabledyn", n, 0.01
    n, dt = case["ours_reference"]
    return "ours-implicit", n, dt


def run_checked(engine, scenario, n, dt, screen, budget):
    """Run after a short screening run (`screen` s, at most 300 steps); returns (result or None, note).
    Skips runs whose estimated full cost exceeds `budget` seconds."""
    duration = float(scenario["solver"]["duration"])
    screen = min(screen, 300 * engines.longest_step(dt))
    if screen < duration:
        s = engines.run(engine, scenario, n, dt, duration=screen)
        if s["diverged"]:
            return None, f"diverged: {s['diverged']}"
        est = s["wall"] / screen * duration
        if est > budget:
            return None, (f"skipped (estimated {est:.0f} s > budget {budget:.0f} s, "
                          f"{est / duration:.3g} s/s)")
    r = engines.run(engine, scenario, n, dt)
    if r["diverged"]:
        return None, f"diverged: {r['diverged']}"
    return r, "ok"


def figures(case, r):
    """The case's figures of merit from a run result: settled values and the sampled history."""
    times, _ = case["history"]
    return {"settled": cases_mod.measure(r["time"], r["tension_top"], r["body_depth"], case["window"]),
            "history": cases_mod.sample_history(r["time"], {"tension_top": r["tension_top"],
                                                            "body_depth": r["body_depth"]}, times)}


def errors(case, criterion, fig, ref):
    """Relative errors of figures `fig` against `ref` under `criterion` ("settled" or "history")."""
    if criterion == "settled":
        return cases_mod.rel_errors(fig["settled"], ref["settled"], case["metrics"])
    return cases_mod.history_errors(fig["history"], ref["history"], case["history"][1])


def search(engine, case, ref, criterion, cache, screen, budget, log):
    """Cheapest (n, dt) meeting TOL against `ref` under `criterion`; returns (best row or None, rows).
    `cache` maps (n, dt) to earlier (result, note) of this engine and case."""
    sc = case["scenario"]
    duration = float(sc["solver"]["duration"])
    rows = []
    for n in ELEMENTS:
        passed = None
        previous = None
        for dt in engines.dt_ladder(engine, sc, n):
            if (n, dt) not in cache:
                cache[(n, dt)] = run_checked(engine, sc, n, dt, screen, budget)
            r, note = cache[(n, dt)]
            if r is None:
                log(f"    {engine:14s} {criterion:8s} n={n:3d} dt={engines.setting_label(dt)}: {note}")
                if note.startswith("skipped"):   # finer meshes and smaller steps only cost more
                    rows.append({"n": n, "dt": dt, "skipped": note})
                    return None, rows
                continue
            fig = figures(case, r)
            err = errors(case, criterion, fig, ref)
            row = {"n": n, "dt": dt, "wall": r["wall"], "s_per_s": r["wall"] / duration,
                   "cpu_per_s": r["cpu"] / duration, "init_wall": r["init_wall"], "err": err,
                   "work": r.get("work")}
            rows.append(row)
            work = f", {engines.work_line(r['work'])}" if r.get("work") else ""
            log(f"    {engine:14s} {criterion:8s} n={n:3d} dt={engines.setting_label(dt)}: err "
                f"{100 * err['max']:.3f} % {row['cpu_per_s']:.4f} CPU s/s{work}")
            if err["max"] <= TOL:
                passed = row
                break
            # smaller steps only while the step still moves the answer (a tolerance that did not bind,
            # the same run to the last digit, moves nothing yet: go on tightening it)
            moved = None if previous is None else errors(case, criterion, fig, previous)["max"]
            if moved is not None and 0.0 < moved < 0.2 * TOL:
                break
            previous = fig
        if passed:
            # re-time the winner and keep the fastest timing (other processes share the cores): at
            # least once more, up to RETIME_RUNS times while the re-runs take under RETIME_BUDGET s
            spent = 0.0
            for _ in range(RETIME_RUNS):
                r2 = engines.run(engine, sc, n, passed["dt"])
                if r2["diverged"]:
                    break
                if r2["wall"] < passed["wall"]:
                    passed["wall"], passed["s_per_s"] = r2["wall"], r2["wall"] / duration
                passed["cpu_per_s"] = min(passed["cpu_per_s"], r2["cpu"] / duration)
                spent += r2["cpu"]
                if spent > RETIME_BUDGET:
                    break
            return passed, rows
    return None, rows


def shipped_peer_step(case, n, peer_ref, log):
    """MoorDyn's step at n segments for shipped_row: the largest of its ladder that stays finite and puts
    the settled figures within SHIPPED_TOL of `peer_ref`; where a smaller step no longer moves them (by
    0.2 SHIPPED_TOL) before that, the larger of the two (the error left is the mesh's). Returns (dt s,
    result, settled errors, met) or None if every step diverged."""
    sc, previous = case["scenario"], None
    for dt in engines.dt_ladder("moordyn", sc, n):
        r = engines.run("moordyn", sc, n, dt)
        if r["diverged"]:
            log(f"    moordyn n={n} dt={dt:.3g}: diverged")
            continue
        fig = figures(case, r)
        err = cases_mod.rel_errors(fig["settled"], peer_ref["settled"], case["metrics"])
        log(f"    moordyn n={n} dt={dt:.3g}: settled error {100 * err['max']:.3f} %, "
            f"{r['cpu'] / float(sc['solver']['duration']):.5f} CPU s/s")
        if err["max"] <= SHIPPED_TOL:
            return dt, r, err, True
        if previous is not None and cases_mod.rel_errors(fig["settled"], previous[3]["settled"],
                                                         case["metrics"])["max"] < 0.2 * SHIPPED_TOL:
            return previous[0], previous[1], previous[2], False
        previous = (dt, r, err, fig)
    return None if previous is None else (*previous[:3], False)


def shipped_row(case, ours_ref, peer_ref, log):
    """Issue 10's shipped-settings figure on the towed case (a transient from the static start at rest):
    our core at the settings of SHIPPED_SCENARIO (cases.shipped_settings) against MoorDyn at SHIPPED_PEER_N
    segments at its cheapest step that reaches the same criterion (shipped_peer_step): the settled top
    tension and body depth (means over the case's last 10 s) each within SHIPPED_TOL of the code's own
    converged reference (`ours_ref`, `peer_ref`: figures()). Where MoorDyn at SHIPPED_PEER_N cannot reach
    it at any step, also its first segment count of SHIPPED_PEER_MORE that does. Timings alternate the
    codes, at least two rounds and up to RETIME_RUNS while they take under 2 RETIME_BUDGET s of CPU; the
    fastest of each kept. Returns the row (JSON) or None."""
    sc = case["scenario"]
    duration = float(sc["solver"]["duration"])
    n_ours, dt_ours, integrator = cases_mod.shipped_settings(SHIPPED_SCENARIO, float(sc["cable"]["length"]))
    engine = f"ours-{integrator}"
    ours = engines.run(engine, sc, n_ours, dt_ours)
    if ours["diverged"]:
        log(f"  shipped settings {engine} n={n_ours} dt={dt_ours:g}: diverged: {ours['diverged']}")
        return None
    err = cases_mod.rel_errors(figures(case, ours)["settled"], ours_ref["settled"], case["metrics"])
    rows = {"ours": {"engine": engine, "n": n_ours, "dt": dt_ours, "err": err, "met": err["max"] <= SHIPPED_TOL,
                     "work": ours["work"], "cpu": ours["cpu"], "wall": ours["wall"]}}
    for n in (SHIPPED_PEER_N, *SHIPPED_PEER_MORE):
        found = shipped_peer_step(case, n, peer_ref, log)
        if found is None:
            break
        dt, r, err, met = found
        rows["moordyn" if n == SHIPPED_PEER_N else "moordyn_met"] = {
            "engine": "moordyn", "n": n, "dt": dt, "err": err, "met": met, "cpu": r["cpu"], "wall": r["wall"]}
        if met:
            break
    if "moordyn" not in rows:
        return None
    spent = 0.0
    for i in range(RETIME_RUNS):
        for v in rows.values():
            r = engines.run(v["engine"], sc, v["n"], v["dt"])
            v["cpu"], v["wall"] = min(v["cpu"], r["cpu"]), min(v["wall"], r["wall"])
            spent += r["cpu"]
        if i >= 1 and spent > 2 * RETIME_BUDGET:
            break
    for v in rows.values():
        v["cpu_per_s"], v["s_per_s"] = v.pop("cpu") / duration, v.pop("wall") / duration
    ours = rows["ours"]
    row = {"scenario": os.path.relpath(SHIPPED_SCENARIO, engines.ROOT), "case": SHIPPED_CASE, "duration": duration,
           "criterion": f"settled {', '.join(case['metrics'])} each within {100 * SHIPPED_TOL:g} % of the code's "
                        f"own reference (means over t = {case['window'][0]:g}-{case['window'][1]:g} s)",
           "tolerance": SHIPPED_TOL, **rows, "cpu_ratio": ours["cpu_per_s"] / rows["moordyn"]["cpu_per_s"],
           "real_time_cpu": 1.0 / ours["cpu_per_s"], "real_time_wall": 1.0 / ours["s_per_s"],
           "load_average": os.getloadavg()}
    if "moordyn_met" in rows:
        row["cpu_ratio_met"] = ours["cpu_per_s"] / rows["moordyn_met"]["cpu_per_s"]
    log(f"  shipped settings: {engine} n={n_ours} dt={dt_ours:g} {ours['cpu_per_s']:.5f} CPU s/s (error "
        f"{100 * ours['err']['max']:.3f} %), {row['real_time_cpu']:.0f}x real time (CPU); ours / MoorDyn at "
        f"n={SHIPPED_PEER_N} {row['cpu_ratio']:.3f}"
        + (f", at n={rows['moordyn_met']['n']} {row['cpu_ratio_met']:.3f}" if "moordyn_met" in rows else ""))
    return row


def scaling(engine, scenario, sim_time, log):
    """CPU seconds per simulated second vs element count on `scenario` from its start (implicit dt 0.05 s,
    explicit codes half their stability-limited ladder top; at most 2000 steps (RK4: 500) or
    `sim_time` s)."""
    out = {}
    for n in SCALING_ELEMENTS:
        dt = 0.05 if engine in engines.IMPLICIT else engines.dt_ladder(engine, scenario, n)[2]
        t_run = min(sim_time, (500 if engine == "ours-rk4" else 2000) * dt)   # explicit steps are tiny
        r = engines.run(engine, scenario, n, dt, duration=t_run)
        out[n] = None if r["diverged"] else r["cpu"] / t_run
        note = "diverged" if out[n] is None else f"{out[n]:.4f} CPU s/s, {r['wall'] / t_run:.4f} wall s/s"
        log(f"    {engine:14s} n={n:3d} dt={dt:.3g}: {note}")
    return out


def machine():
    """Machine, library versions, the core's commit and the load average, for the record."""
    import subprocess
    from importlib.metadata import PackageNotFoundError, version
    commit = subprocess.run(["git", "-C", engines.ROOT, "describe", "--always", "--dirty"], capture_output=True,
                            text=True).stdout.strip()
    info = {"python": platform.python_version(), "numpy": np.__version__,
            "platform": platform.platform(), "cpu": platform.processor(), "commit": commit,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_average": os.getloadavg()}
    try:
        import scipy
        info["scipy"] = scipy.__version__
    except ImportError:
        pass
    for package in ("moordyn", "cabledyn", "numba"):
        try:
            info[package] = version(package)
        except PackageNotFoundError:
            pass
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
        info["cores"] = os.cpu_count()
    except OSError:
        pass
    return info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs, coarser references (~3 min)")
    ap.add_argument("--cases", default="towed,flume,mooring",
                    help="comma list of case-name prefixes (default: all)")
    ap.add_argument("--engines", default=",".join(engines.ENGINES))
    ap.add_argument("--out", default=os.path.join(engines.ROOT, "results", "bench", "benchmark.json"))
    ap.add_argument("--tables", nargs="+", metavar="JSON",
                    help="only print the tables of earlier result files (later files' cases win)")
    args = ap.parse_args(argv)
    if args.tables:
        merged = {"cases": {}}
        for path in args.tables:
            with open(path) as f:
                rep = json.load(f)
            merged["cases"].update(rep["cases"])
            merged["scaling"] = rep.get("scaling") or merged.get("scaling")
            merged["shipped"] = rep.get("shipped") or merged.get("shipped")
        if merged["scaling"]:
            merged["scaling"] = {e: {int(n): v for n, v in row.items()} for e, row in merged["scaling"].items()}
        print_tables(merged)
        return
    log = lambda s: print(s, flush=True)  # noqa: E731
    all_cases = cases_mod.all_cases(args.quick)
    wanted = [p.strip() for p in args.cases.split(",") if p.strip()]
    selected = {k: v for k, v in all_cases.items() if any(k.startswith(p) for p in wanted)}
    eng = [e.strip() for e in args.engines.split(",") if e.strip()]
    budget = 25.0 if args.quick else 60.0
    report = {"machine": machine(), "quick": args.quick, "tolerance": TOL, "cases": {}}
    t_start = time.perf_counter()
    for name, case in selected.items():
        sc = case["scenario"]
        duration = float(sc["solver"]["duration"])
        screen = min(duration, max(2.0, 0.1 * duration))
        log(f"\n== {name}: {duration:g} s simulated, metrics {', '.join(case['metrics'])} "
            f"over t = {case['window'][0]:g}-{case['window'][1]:g} s")
        entry = {"duration": duration, "metrics": case["metrics"], "engines": {}}
        computed = {}
        for e in eng:
            why = engines.not_modelled(e, sc)
            if why:
                entry["engines"][e] = {"not_modelled": why}
                log(f"  {e}: cannot model this case: {why}")
                continue
            ref_engine, n_ref, dt_ref = reference_settings(e, case, args.quick)
            key = (ref_engine, n_ref, dt_ref)
            if key not in computed:
                r = engines.run(ref_engine, sc, n_ref, dt_ref)
                computed[key] = None if r["diverged"] else figures(case, r)
                log(f"  reference {ref_engine} n={n_ref} dt={dt_ref:.3g}: "
                    + (f"diverged: {r['diverged']}" if r["diverged"] else
                       ", ".join(f"{m} {computed[key]['settled'][m]:.5g}" for m in case["metrics"])
                       + f" ({r['wall']:.1f} s wall)"))
            ref = computed[key]
            entry["engines"][e] = {"reference": None if ref is None else
                                   {"engine": ref_engine, "n": n_ref, "dt": dt_ref,
                                    "figures": ref["settled"]}}
            if ref is None:
                continue
            cache = {}
            for criterion in CRITERIA:
                # RK4 is far off the pace (see docs/performance.md): half the budget keeps the run short
                b = budget / 2 if e == "ours-rk4" else budget
                best, rows = search(e, case, ref, criterion, cache, screen, b, log)
                entry["engines"][e][criterion] = {"best": best, "rows": rows}
        refs = {k[0]: v for k, v in computed.items() if v is not None}
        for peer in PEERS:
            if peer in refs and "ours-implicit" in refs:
                entry.setdefault("converged_difference", {})[peer] = {
                    "settled": cases_mod.rel_errors(refs["ours-implicit"]["settled"], refs[peer]["settled"],
                                                    case["metrics"]),
                    "history": cases_mod.history_errors(refs["ours-implicit"]["history"],
                                                        refs[peer]["history"], case["history"][1])}
        if name == SHIPPED_CASE and "ours-implicit" in refs and "moordyn" in refs:
            log(f"\n== shipped settings ({os.path.relpath(SHIPPED_SCENARIO, engines.ROOT)}) against MoorDyn at "
                f"n={SHIPPED_PEER_N}, {name}, settled within {100 * SHIPPED_TOL:g} %")
            report["shipped"] = shipped_row(case, refs["ours-implicit"], refs["moordyn"], log)
        report["cases"][name] = entry
        write(report, args.out)           # after every case: a failure later keeps what was measured
    towed = [k for k in selected if k.startswith("towed")]
    if towed:
        log(f"\n== cost vs element count ({towed[0]}, 20 s from the static start)")
        report["scaling"] = {e: scaling(e, all_cases[towed[0]]["scenario"], 20.0, log) for e in eng
                             if e != "ours-adaptive"}     # its steps are its own: no fixed-step cost
    report["total_wall"] = time.perf_counter() - t_start
    report["load_average_end"] = os.getloadavg()
    print_tables(report)
    write(report, args.out)
    log(f"\nwritten {args.out} ({report['total_wall']:.0f} s)")


def write(report, path):
    """The report as JSON to `path` (its folder created)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(report, f, indent=1, default=float)


def print_tables(report):
    """Markdown tables of the cheapest 1 % settings, the ratios, the scaling and the cross-check."""
    for criterion in CRITERIA:
        print(f"\n### criterion: {criterion}\n")
        print("| case | code | elements | dt (s) | error reached | wall s per sim s | CPU s per sim s "
              "| x real time (wall) | ours/MoorDyn (wall, CPU) | ours/CableDyn (wall, CPU) |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name, entry in report["cases"].items():
            peers = {p: (entry["engines"].get(p) or {}).get(criterion, {}).get("best") for p in PEERS}
            for e, v in entry["engines"].items():
                if "not_modelled" in v:
                    print(f"| {name} | {e} | – | – | cannot model: {v['not_modelled']} | – | – | – | – | – |")
                    continue
                res = v.get(criterion) or {}
                b = res.get("best")
                if not b:
                    skipped = [r for r in res.get("rows", []) if "skipped" in r]
                    why = (f"screening passed at n={skipped[0]['n']} dt={engines.setting_label(skipped[0]['dt'])}, "
                           + skipped[0]["skipped"].split(", ", 1)[-1].rstrip(")")) if skipped else "–"
                    print(f"| {name} | {e} | – | – | none within budget | {why} | – | – | – | – |")
                    continue
                ratios = [f"{b['s_per_s'] / peers[p]['s_per_s']:.2f}, {b['cpu_per_s'] / peers[p]['cpu_per_s']:.2f}"
                          if peers[p] and e.startswith("ours") else "" for p in PEERS]
                print(f"| {name} | {e} | {b['n']} | {engines.setting_label(b['dt'])} | {100 * b['err']['max']:.2f} % | "
                      f"{b['s_per_s']:.5f} | {b['cpu_per_s']:.5f} | {1 / b['s_per_s']:.0f} | {' | '.join(ratios)} |")
    shipped = report.get("shipped")
    if shipped:
        print(f"\n### shipped settings ({shipped['scenario']}), {shipped['case']}: the towed 120 m transient from "
              f"rest, {shipped['duration']:g} s; {shipped['criterion']}\n")
        print("| code | elements | dt (s) | settled error | CPU s per sim s | wall s per sim s "
              "| x real time (CPU, wall) | ours / this (CPU) |")
        print("|---|---|---|---|---|---|---|---|")
        for key in ("ours", "moordyn", "moordyn_met"):
            v = shipped.get(key)
            if v is None:
                continue
            ratio = "" if key == "ours" else f"**{shipped['ours']['cpu_per_s'] / v['cpu_per_s']:.3f}**"
            label = f"{v['engine']} (the scenario's settings)" if key == "ours" else v["engine"]
            print(f"| {label} | {v['n']} | {v['dt']:.3g} | {100 * v['err']['max']:.3f} %"
                  f"{'' if v['met'] else ' (not met)'} | {v['cpu_per_s']:.5f} | {v['s_per_s']:.5f} | "
                  f"{1 / v['cpu_per_s']:.0f}, {1 / v['s_per_s']:.0f} | {ratio} |")
    if report.get("scaling"):
        print("\n| code | " + " | ".join(f"n={n}" for n in SCALING_ELEMENTS) + " |  (CPU s per sim s)")
        print("|---|" + "---|" * len(SCALING_ELEMENTS))
        for e, row in report["scaling"].items():
            print(f"| {e} | " + " | ".join("div" if row.get(n) is None else f"{row[n]:.4f}"
                                           for n in SCALING_ELEMENTS) + " |")
    print("\nconverged answers, ours vs the others (settled: relative difference; history: max difference "
          "over the run / peak):")
    for name, entry in report["cases"].items():
        diffs = entry.get("converged_difference") or {}
        for peer, d in ({"moordyn": diffs} if "settled" in diffs else diffs).items():   # older files: MoorDyn's
            print(f"  {name:18s} vs {peer:8s} settled " + ", ".join(f"{m} {100 * d['settled'][m]:.2f} %"
                                                                     for m in entry["metrics"])
                  + "; history " + ", ".join(f"{m} {100 * v:.2f} %" for m, v in d["history"].items()
                                             if m != "max"))

if __name__ == "__main__":
    main()
