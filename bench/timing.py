"""Timing helpers shared by the bench scripts (profile_core.py, python_cost.py, kernel_split.py): a
Simulation stepped once before any timing, one timed Simulation.step, and a module's function replaced
or spied on inside a block (kernels._alpha_step, GeneralizedAlpha.step)."""
import contextlib
import time


def warm_simulation(core, sc, compiled=None):
    """core.Simulation(sc, compiled) after one step of sc.solver.dt: the kernels compiled (or loaded from
    the cache) before any timing. `core` is the package (cable_core, or another copy of it)."""
    sim = core.Simulation(sc, compiled=compiled)
    sim.step(sc.solver.dt)
    return sim


def timed_step(sim, duration: float) -> dict:
    """One sim.step(duration) timed: wall and cpu (s of wall clock and of process time), steps (internal
    steps taken) and work (Simulation.work over it)."""
    start = sim.work
    wall, cpu = time.perf_counter(), time.process_time()
    sim.step(duration)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    work = {k: v - start[k] for k, v in sim.work.items()}
    return {"wall": wall, "cpu": cpu, "steps": work["steps"], "work": work}


@contextlib.contextmanager
def replaced(owner, name: str, make):
    """Inside the block owner.name is make(original); restored afterwards, also on an error. Yields the
    original."""
    original = getattr(owner, name)
    setattr(owner, name, make(original))
    try:
        yield original
    finally:
        setattr(owner, name, original)


def spy(original, before=None, after=None):
    """`original` wrapped: each call (positional arguments) runs before(args) ahead of it and after(args,
    result) behind it (either may be None), then returns its result."""
    def spying(*args):
        if before is not None:
            before(args)
        result = original(*args)
        if after is not None:
            after(args, result)
        return result
    return spying


def spied(owner, name: str, before=None, after=None):
    """replaced(owner, name, ...) by spy(original, before, after): a context manager."""
    return replaced(owner, name, lambda original: spy(original, before, after))
