"""The compiled path's numbers do not depend on the host's BLAS kernel: OpenBLAS picks its kernels by CPU
or by OPENBLAS_CORETYPE (a host with an empty environment, e.g. the C host of test_fmu_hosts, autodetects
where the shell had it set), and its FMA kernels round differently from the plain ones. The compiled path
solves its banded systems with the kernel's own LU (kernels._newton_matrix_solve), so the same scenario
gives the same bits under any kernel choice; before, the consistent initial accelerations and RK4's
stages went through LAPACK's dgbsv and differed in the last bits (Haswell/Zen against Prescott)."""
import os
import platform
import subprocess
import sys

import pytest

from support import ROOT

PROBE = """
import hashlib, numpy as np
from cable_core.scenario import load_scenario
from cable_core.simulation import Simulation
digest = hashlib.md5()
for name, over in (("paper_release_1p543", {}), ("paper_release_1p543", {"solver.integrator": "rk4",
                   "solver.dt": 1e-4}), ("mooring_catenary_seabed", {})):
    sim = Simulation(load_scenario(f"scenarios/{name}.toml", overrides=over), compiled=True)
    sim.step(0.1 if not over else 0.005)
    for a in (sim.state.q, sim.state.v, sim.state.acc):
        digest.update(np.ascontiguousarray(a).tobytes())
print(digest.hexdigest())
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="OpenBLAS x86 kernel names")
def test_compiled_results_do_not_depend_on_the_blas_kernel():
    digests = []
    for core in ("Haswell", "Prescott"):           # FMA kernels / plain SSE3 kernels
        env = {**os.environ, "OPENBLAS_CORETYPE": core, "CABLE_CORE_JIT": "1"}
        run = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True, text=True,
                             timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        digests.append(run.stdout.strip())
    assert digests[0] == digests[1]
