"""Time-domain simulation of one scenario (the paper's Fig. 3 loop): inputs, payout, integration,
outputs, divergence handling and complete save / restore of the state."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import kernels, validation
from .drive import follow
from .ends import EndMotions, Schedule
from .errors import InputError, ReelInLimitError, SolverDivergence
from .integrators import (MATRIX_KEYS, RK4, DynamicState, GeneralizedAlpha, StepFailure, accelerations,
                          rk4_stable_step)
from .model import CableModel
from .monitor import RunMonitor
from .outputs import monitored_outputs, state_outputs, with_inputs
from .payout import change_length
from .results import Recorder, record_run
from .scenario import load_scenario
from .static import initial_guess, solve_static
from .validation import decode_state, encode_state
from .validation import duration as checked_duration

# A failed step is retried with the step halved up to this many times before SolverDivergence; a step
# in which an element snaps from slack to taut is halved as often, then accepted (Simulation._snapped),
# if the halved steps reach the element's axial period (longer ones cannot follow the snap)
MAX_STEP_HALVINGS = 4
SNAP_STRAIN_WIDTHS = 10.0     # "well taut": a strain above this many slack_smoothing widths
BOUNCE_PENETRATIONS = 10.0    # a bounce: leaving the seabed from this many resting penetrations w / k
# error-controlled steps (solver.tolerance > 0): the step-size controller's safety factor and its bounds on
# the ratio of successive guesses (the generalized-alpha scheme degrades on abrupt ratio changes; no
# accepted step is more than 1 / STEP_RATIO_MIN times the one before); the shortest step, as a fraction
# of solver.dt, below which a step over the tolerance is accepted
STEP_SAFETY = 0.9
STEP_RATIO_MIN, STEP_RATIO_MAX = 0.5, 1.5
MIN_STEP_FRACTION = 2.0 ** -10


class _Rejected(Exception):
    """An error-controlled internal step was undone: its local error estimate (m) exceeded
    solver.tolerance, or (error None) it failed or a slack element snapped taut within it."""

    def __init__(self, error: float | None):
        self.error = error
        super().__init__(error)


@dataclass
class Result:
    """Recorded run: ``time`` (k,) s, ``outputs[name]`` (k,) in OUTPUT_UNITS, node-position snapshots
    (a list of (n_i, 3) arrays in m, node 0 = top) at ``snapshot_times`` (s)."""
    time: np.ndarray
    outputs: dict
    snapshot_times: np.ndarray
    snapshots: list = field(default_factory=list)


class Simulation:
    """Dynamic simulation of scenario ``sc`` starting from its initial condition at solver.t_start.

    compiled: use the numba kernel (None: if available, see CableModel)."""

    def __init__(self, sc, compiled: bool | None = None):
        self.scenario = sc
        self.model = CableModel(sc, compiled)
        self.ends = EndMotions(sc)      # the end motions: commanded, advanced and snapshotted here only
        self.integrator = (RK4() if sc.solver.integrator == "rk4" else
                           GeneralizedAlpha(sc.solver.rho_inf, sc.solver.newton_tol,
                                            sc.solver.max_newton_iterations, sc.solver.reuse_newton_matrix))
        self.nominal_element = sc.winch.element_length
        self._payout_schedule = Schedule(np.asarray(sc.winch.payout_schedule, dtype=float).reshape(-1, 2))
        self._payout_command: float | None = None    # set_inputs' payout rate (m/s) ...
        self._payout_slope = 0.0                     # ... changing at this rate (m/s^2) ...
        self._payout_command_time = float(sc.solver.t_start)   # ... from this time (s)
        self._length_rate = 0.0         # payout rate (m/s) of the last internal step: the damper's input
        self.time = float(sc.solver.t_start)
        self._payout_actual = self.payout_rate(self.time)    # the winch drive's rate (m/s): starts on its setpoint
        self.steps = 0
        self.rejected_steps = 0         # internal steps retried shorter (failed, a snap to resolve, over tolerance)
        self._h_next = float(sc.solver.dt)   # error-controlled steps: the controller's next step (s)
        self.status = "ready"           # "ready", "running" after a step, "failed" after a solver error
        self._cache_key = None          # (state, element lengths) of the cached model evaluation
        self._cached = None
        self._outputs_of, self._state_outputs = None, None   # (the evaluation, its outputs.state_outputs)
        self._axial_periods = (None, None)   # (element lengths, their axial periods in s): _snapped's
        self._contact_key = None        # (state, element lengths) of the cached seabed penetrations
        self._contact_cached = None
        if sc.initial.method == "static":
            q = solve_static(sc, self.model).positions
            v_free = np.array(sc.initial.ship_velocity, dtype=float)
        else:
            q = initial_guess(self.model, sc)
            v_free = np.zeros(3)
        v = np.tile(v_free, (self.model.n_nodes, 1))
        start = self.ends.kinematics(self.time, self.model.n_nodes, acceleration=True)
        v[start.nodes] = start.v
        acc = accelerations(self.model, q, v, self.time, start, counters=self.integrator.counters)  # consistent start
        self.state = DynamicState(q, v, acc, acc.copy())
        self.monitor = RunMonitor()
        self.monitor.observe(self.time, self.outputs())

    @property
    def work(self) -> dict:
        """Work done so far (cumulative over every internal step, rejected ones included): accepted and
        rejected internal steps, Newton iterations, LU factorizations (nlu), force evaluations (nfev)
        and Jacobian evaluations (njev); counts, as scipy's OdeSolver's. Not part of the state."""
        c = self.integrator.counters
        return {"steps": self.steps, "rejected_steps": self.rejected_steps,
                "newton_iterations": c.newton_iterations, "lu_factorizations": c.lu_factorizations,
                "function_evaluations": c.function_evaluations, "jacobian_evaluations": c.jacobian_evaluations}

    @property
    def extremes(self) -> dict:
        """Extremes of tension_top, tension_bottom, tension_min, tension_max, body_depth and
        slack_length over every internal step taken: name -> {"min", "time_of_min", "max", "time_of_max"}."""
        return self.monitor.extremes

    @property
    def slack_events(self) -> list:
        """Slack and snap events so far: [{"start", "end" (None while slack), "max_slack_length",
        "snap_tension", "time_of_snap"}] (s, m, N); see monitor.py."""
        return self.monitor.slack_events

    # ----------------------------------------------------------------- inputs
    def set_inputs(self, ship_velocity=None, payout_rate=None, ship_velocity_derivative=None,
                   payout_rate_derivative=None) -> None:
        """Override the scenario schedules from now on: top-end velocity (m/s, world) and payout rate
        (m/s, positive out; the setpoint of the winch drive, see winch.max_acceleration, which starts
        at the schedule's rate at t_start). Each is held until the next call, or changes linearly from
        now at its derivative (m/s^2) given in the same call (an FMU master's input interpolation); an
        input that would leave its range at the end of a later ``step`` makes that step raise InputError.

        All are checked (shape, type, the schema's range: scenario.input_limits()) before any is
        applied; InputError names the field and leaves the simulation unchanged."""
        v = None if ship_velocity is None else validation.ship_velocity(ship_velocity)
        p = None if payout_rate is None else validation.payout_rate(payout_rate)
        dv = np.zeros(3) if ship_velocity_derivative is None else \
            validation.ship_velocity_derivative(ship_velocity_derivative)
        dp = 0.0 if payout_rate_derivative is None else validation.payout_rate_derivative(payout_rate_derivative)
        for name, value, derivative in (("ship_velocity", v, ship_velocity_derivative),
                                        ("payout_rate", p, payout_rate_derivative)):
            if derivative is not None and value is None:
                raise InputError(f"{name}_derivative", f"needs {name} in the same call (the value it changes from)")
        if v is not None and (self.ends.top is None or not self.ends.top.prescribed):
            raise InputError("ship_velocity", f"the scenario's top end is {self.scenario.top.type!r}, not "
                             "'prescribed': its velocity cannot be set")
        if v is not None:
            self.ends.top.set_velocity(v, self.time, dv)
        if p is not None:
            self._payout_command, self._payout_slope, self._payout_command_time = p, dp, self.time

    def payout_rate(self, t: float) -> float:
        """Commanded payout rate (m/s) at time t, the winch drive's setpoint: the input (held or
        linear in time), else the scenario schedule."""
        if self._payout_command is not None:
            return self._payout_command + self._payout_slope * (t - self._payout_command_time)
        return float(self._payout_schedule.at(t)[0]) if self._payout_schedule.rows.size else 0.0

    @property
    def payout_rate_actual(self) -> float:
        """The winch's actual payout rate (m/s): its setpoint followed within winch.max_acceleration."""
        return self._payout_actual

    def _check_ramps(self, dt: float) -> None:
        """InputError if a linearly changing input would leave its range within the next dt s."""
        t = self.time + dt
        if self._payout_command is not None and self._payout_slope != 0.0:
            validation.ramp_end("payout_rate_derivative", self.payout_rate(t), "payout_rate", dt)
        top = self.ends.top
        if top is not None and top.commanded is not None and np.any(top.commanded_slope != 0.0):
            validation.ramp_end("ship_velocity_derivative", top.commanded_velocity(t), "ship_velocity", dt)

    # ----------------------------------------------------------------- stepping
    def step(self, dt: float) -> None:
        """Advance by dt seconds in equal internal steps no longer than solver.dt. Time accumulates the
        internal steps, so one step(2.0) and ten step(0.2) with solver.dt = 0.1 are bit-identical.
        With solver.tolerance > 0 the internal steps are error-controlled instead (_controlled_steps),
        and the step ends exactly at the time it started plus dt.

        Raises SolverDivergence / ReelInLimitError (a command that reels in below winch.min_length;
        when only the drive, still running down after the command stopped reeling in, would, the winch
        brakes to rest instead); the simulation then stays at the state reached after the last
        successful internal step.
        """
        dt = checked_duration("dt", dt)
        self._check_ramps(dt)
        try:
            if self.scenario.solver.tolerance > 0.0:
                self._controlled_steps(self.time + dt)
            else:
                n = max(1, math.ceil(dt / self.scenario.solver.dt - 1e-9))
                for _ in range(n):
                    self._internal_step(dt / n, MAX_STEP_HALVINGS)
        except (SolverDivergence, ReelInLimitError):
            self.status = "failed"
            raise
        self.status = "running"

    def _controlled_steps(self, t_end: float) -> None:
        """Advance to t_end (s) in error-controlled internal steps: each step's local position error
        estimate e (m, _local_error) must be at most solver.tolerance, else the step is undone and
        retried shorter (at half the step if it failed or a slack element snapped taut in it). After
        a step of h with the guess g (h < g where it was shortened to land on t_end) the next guess is
        h * STEP_SAFETY (tol / e)^(1/3), at least STEP_RATIO_MIN h; where that is not below h, it is
        at least g and at most STEP_RATIO_MAX g, h / STEP_RATIO_MIN and solver.dt (so a step shortened
        to land does not hold the guess down: with calls of step(solver.dt) the steps return to
        solver.dt, which a bound of STEP_RATIO_MAX h never allowed from h = solver.dt / 2). The steps
        left to t_end are shortened to equal ones where the next would overshoot it, and the last ends
        on t_end exactly. Steps at or below MIN_STEP_FRACTION * solver.dt are accepted unchecked (and
        halved on failure or snap as fixed steps are)."""
        sv = self.scenario.solver
        tol, h_min = sv.tolerance, MIN_STEP_FRACTION * sv.dt
        while self.time < t_end:
            remaining, guess = t_end - self.time, min(self._h_next, sv.dt)
            n = max(1, math.ceil(remaining / guess - 1e-9))
            h = remaining / n
            try:
                error = self._internal_step(h, MAX_STEP_HALVINGS, tol if h > h_min else 0.0,
                                            t_end if n == 1 else None)
            except _Rejected as rejected:
                self.rejected_steps += 1
                self._h_next = h * (STEP_RATIO_MIN if rejected.error is None else
                                    max(STEP_RATIO_MIN, STEP_SAFETY * (tol / rejected.error) ** (1.0 / 3.0)))
                continue
            if error is None:               # (unchecked) resolved by halving: go on at half the step
                factor = STEP_RATIO_MIN
            elif error == 0.0:
                factor = math.inf
            else:
                factor = max(STEP_RATIO_MIN, STEP_SAFETY * (tol / error) ** (1.0 / 3.0))
            if factor >= 1.0:               # grow from the guess (kept by a step shortened to land on t_end)
                self._h_next = min(sv.dt, STEP_RATIO_MAX * guess, h / STEP_RATIO_MIN, max(guess, h * factor))
            else:
                self._h_next = max(h_min, h * factor)

    def _local_error(self, before: DynamicState, after: DynamicState, h: float) -> float:
        """Local position error estimate (m) of one generalized-alpha step of h s (Zienkiewicz & Xie
        1991): h^2 |beta - 1/6| |acc_{n+1} - acc_n|, the distance between the scheme's update and the
        cubic through the two accelerations, largest over the free nodes' components."""
        d = after.acc - before.acc
        d[self.model.prescribed_nodes()] = 0.0
        return h * h * abs(self.integrator.beta - 1.0 / 6.0) * float(np.abs(d).max())

    def _internal_step(self, h: float, halvings_left: int, tolerance: float = 0.0,
                       t_end: float | None = None) -> float | None:
        """One internal step of h s (ending at t_end exactly, if given), halved on failure or snap;
        returns its local error estimate (m), None if it was halved. With tolerance (m) > 0 (an
        error-controlled step), a step whose estimate exceeds it, that fails or in which a slack
        element snaps taut is undone instead and raises _Rejected."""
        saved = self.snapshot()
        t = self.time
        tension_before = self._evaluation().tension
        resolving = halvings_left > 0 and (self.model.props.slack_width > 0.0 or self.model.seabed is not None)
        geometry = self._slack_and_contact() if resolving else None   # (_snapped, _lifted_off)
        try:
            winch = self.scenario.winch
            setpoint_end = self.payout_rate(t + h)
            actual, rate = follow(self._payout_actual, self.payout_rate(t), setpoint_end, h,
                                  winch.max_acceleration, winch.time_constant)
            self._payout_actual, self._length_rate = actual, rate     # rate: the step's mean
            if rate != 0.0:
                new_length = self.model.L.sum() + rate * h
                if new_length < winch.min_length:
                    if setpoint_end < 0.0:                    # the command itself reels in past the limit
                        raise ReelInLimitError(t, new_length, winch.min_length)
                    # only the drive's run-down would: the winch brakes to rest at the limit
                    self._payout_actual = self._length_rate = rate = 0.0
            if rate != 0.0:
                self.state = change_length(self.model, self.state, rate * h, rate, self.nominal_element)
            motions, integrator, n = self.ends, self.integrator, self.model.n_nodes
            motions.advance(t, h)
            ends = tuple([motions.kinematics(t + c * h, n, integrator.end_accelerations) for c in integrator.stages])
            before = self.state
            with np.errstate(all="ignore"):     # a blow-up is detected and reported, not warned about
                self.state = integrator.step(self.model, self.state, t, h, rate, ends, tension_before > 0.0)
            error = self._local_error(before, self.state, h) if tolerance > 0.0 else 0.0
            if error > tolerance > 0.0:
                raise _Rejected(error)
            if self.integrator.last_evaluation is not None:      # the compiled step evaluated it
                self._cache_key, self._cached = (self.state, self.model.L), self.integrator.last_evaluation
            if resolving:
                after, shortest = self._slack_and_contact(t + h), h * 0.5 ** halvings_left
                if self._snapped(geometry[0], after[0], shortest):
                    raise StepFailure("a slack element snapped taut within the step: resolving it", 0)
                if self._lifted_off(geometry[1], after[1], shortest):
                    raise StepFailure("the cable bounced off the seabed within the step: resolving it", 0)
        except StepFailure as failure:
            self.restore(saved)
            if tolerance > 0.0:             # the controller retries it shorter
                raise _Rejected(None) from None
            if halvings_left > 0 and not self._rk4_unstable(h):   # (halving cannot undo an RK4
                self.rejected_steps += 1                        # instability grown over the steps before)
                self._internal_step(0.5 * h, halvings_left - 1)
                self._internal_step(0.5 * h, halvings_left - 1, t_end=t_end)
                return None
            element = min(failure.node, self.model.n_nodes - 2)
            raise SolverDivergence(t, max(element, 0), failure.cause + self._step_note()) from None
        except (ReelInLimitError, _Rejected):
            self.restore(saved)
            raise
        self.time = t + h if t_end is None else t_end
        self.steps += 1
        self.monitor.observe(self.time, monitored_outputs(self.model, self.state.q, self._evaluation()))
        return error

    def _rk4_unstable(self, h: float) -> float:
        """RK4's stable step estimate (s, rk4_stable_step) if the integrator is RK4 and a step of h s
        exceeds it, else 0."""
        if self.integrator.name != "rk4":
            return 0.0
        stable = rk4_stable_step(self.model)
        return stable if h > stable else 0.0

    def _step_note(self) -> str:
        """What a SolverDivergence adds to its cause: with RK4, whether solver.dt is above its stable step
        (rk4_stable_step), which it then names; else nothing."""
        dt = self.scenario.solver.dt
        if not (stable := self._rk4_unstable(dt)):
            return ""
        return (f"; solver.dt = {dt:.3g} s is above RK4's stable step estimate {stable:.3g} s (the axial mode "
                f"of the shortest element, cable.axial_damping_ratio = {self.model.props.damping_ratio:g}): "
                "shorten solver.dt or take solver.integrator = \"implicit\"")

    def snapshot(self) -> dict:
        """Everything that determines the future, by reference, without copies (a step replaces the
        arrays, never writes into them): give it to restore(). The one field list: an internal step's
        undo, the FMU's discarded do_step and checkpoint() / rollback() (which copy) all take it. Valid
        while no caller writes into the simulation's arrays in place; checkpoint() is the safe copy."""
        s = self.state
        return {"q": s.q, "v": s.v, "acc": s.acc, "a": s.a, "L": self.model.L, "time": self.time,
                "steps": self.steps,
                "next_step": self._h_next,                  # the step-size controller's guess (s)
                "payout_command": self._payout_command, "payout_slope": self._payout_slope,
                "payout_command_time": self._payout_command_time,
                "payout_actual": self._payout_actual,       # the winch drive's state
                "length_rate": self._length_rate,           # the last step's payout rate: the damper reads it
                **self.integrator.saved(),                  # a kept Newton matrix (solver.reuse_newton_matrix)
                **self.ends.state()}

    def restore(self, d: dict) -> None:
        """Return to a snapshot() (its values as they are: rollback copies them first)."""
        if d["L"] is not self.model.L and not np.array_equal(d["L"], self.model.L):
            self.model.set_lengths(d["L"])
        self.state = DynamicState(d["q"], d["v"], d["acc"], d["a"])
        self.time, self.steps, self._h_next = d["time"], d["steps"], d["next_step"]
        self._payout_command, self._payout_slope = d["payout_command"], d["payout_slope"]
        self._payout_command_time, self._payout_actual = d["payout_command_time"], d["payout_actual"]
        self._length_rate = d["length_rate"]
        self.integrator.restore(d, self.model)
        self.ends.restore(d)
        self._cache_key = None          # re-evaluated on demand

    def _slack_and_contact(self, t: float | None = None) -> tuple:
        """The elements' axial strains (ne,) at the current state (its evaluation's, at time t: the compiled
        step hands it on) and the seabed penetrations (m, (ne, ng); CableModel.seabed_penetrations, once
        per state; None without a seabed): the snap and bounce tests read them before and after a step."""
        state, L = self.state, self.model.L
        if self._contact_key is None or self._contact_key[0] is not state or self._contact_key[1] is not L:
            self._contact_key, self._contact_cached = (state, L), self.model.seabed_penetrations(state.q)
        return self._evaluation(t).strain, self._contact_cached

    def _snapped(self, before: np.ndarray, after: np.ndarray, shortest: float) -> bool:
        """Whether an element went from slack (strain before (ne,) <= 0) to well taut (strain after
        beyond SNAP_STRAIN_WIDTHS blend widths) in one step on the tension-only law, and the halved
        steps, down to `shortest` (s), reach that
        element's axial period 2 pi L sqrt(m / EA) (m with the axial added mass). The snap, an impact
        that lasts about half that period, is then not resolved, and the implicit step would overshoot
        it by about EA v h / L: the step is halved (down to MAX_STEP_HALVINGS). Steps that stay longer
        than the period cannot follow the snap either; halving them only changes the step size, which
        rings the unresolved axial mode (2 elements of the flume at 0.1 s: 22 slack events and 442 N
        peaks against 1 and 16 N unhalved, a fine reference never going slack at 15.8 N). The test
        reads the strain, not the tension: the axial damper's rate term makes a slack element that is
        closing pull (T > 0 at a strain < 0) and one that overshot carry little (837 N at a strain of
        1.45e-3, 72 kN elastic), so a test on the tension missed the snaps of a line lowered onto the
        seabed, and the elastic energy of their unresolved overshoot came back as motion (+450 J over
        a 60 s hold, tests/test_seabed.py)."""
        p = self.model.props
        width = p.slack_width
        if width <= 0.0 or before.size != after.size or before.min() > 0.0:   # compression allowed,
            return False                                    # re-meshed, or no element was slack
        L = self.model.L
        if self._axial_periods[0] is not L:                 # once per mesh (a new mesh is a new array)
            self._axial_periods = (L, 2.0 * np.pi * L * np.sqrt((p.mass_per_length + p.ca_t * p.rho_area) / p.EA))
        period = self._axial_periods[1]
        return bool(np.any((before <= 0.0) & (after > SNAP_STRAIN_WIDTHS * width) & (period >= shortest)))

    def _lifted_off(self, before: np.ndarray | None, after: np.ndarray | None, shortest: float) -> bool:
        """Whether the cable left the seabed within one step from a penetration (before, after: (ne, ng) m
        at the Gauss points, CableModel.seabed_penetrations) beyond BOUNCE_PENETRATIONS times the
        resting one w / k, and the halved steps, down to `shortest` (s), reach the contact's period
        2 pi sqrt((m + m_a,n) / k) (36 ms for 30 mm of cable at the default stiffness). A bounce the step
        does not resolve gains energy (a line landing on a 15 % slope: +11.4 J in one converged 50 ms step
        as two points lifted off from 7.6 mm, -1.75 J in 16 substeps). The towed body's point contact is
        not tested here."""
        if before is None or before.shape != after.shape:       # no seabed, or re-meshed
            return False
        p, seabed = self.model.props, self.model.seabed
        resting = np.linalg.norm(p.weight) / seabed.stiffness
        period = 2.0 * np.pi * np.sqrt((p.mass_per_length + p.ca_n * p.rho_area) / seabed.stiffness)
        return bool(period >= shortest and np.any((before > BOUNCE_PENETRATIONS * resting) & (after <= 0.0)))

    # ----------------------------------------------------------------- outputs
    def outputs(self) -> dict:
        """Outputs at the current state (names and units: OUTPUT_UNITS)."""
        ev = self._evaluation()
        if self._outputs_of is not ev:      # the state's part: once per evaluation, i.e. per state and mesh
            self._outputs_of, self._state_outputs = ev, state_outputs(self.model, self.state.q, self.state.v, ev)
        top = self.ends.top
        ship_v = top.velocity(self.time) if top is not None else self.state.v[0]
        return with_inputs(self._state_outputs, self.time, ship_v, self.payout_rate(self.time), self._payout_actual)

    def node_positions(self) -> np.ndarray:
        """Node positions (N+1, 3) in m, node 0 = top."""
        return self.state.q.copy()

    def node_tangents(self) -> np.ndarray:
        """Unit tangents (N+1, 3) of the centreline at the nodes, pointing from top to bottom."""
        return self._evaluation().tangents.copy()

    def _evaluation(self, t: float | None = None):
        """The model evaluated at the current state, at its time t (s; default self.time), computed
        once per state (outputs and tangents are both asked for after every step by the ROS node and
        the FMU)."""
        state, L = self.state, self.model.L
        if self._cache_key is None or self._cache_key[0] is not state or self._cache_key[1] is not L:
            self._cache_key = (state, L)
            self._cached = self.model.evaluate(self.state.q, self.state.v, self.state.acc,
                                               self.time if t is None else t, payout_rate=self._length_rate)
        return self._cached

    def run(self, duration: float | None = None, progress=None) -> Result:
        """Run for ``duration`` s (default solver.duration), recording outputs at the start, every
        solver.output_interval and at the end, and snapshots every solver.snapshot_interval and at
        the end (results.record_run: the same rule as the CLI's files).

        ``progress(fraction)`` is called after each output step. On SolverDivergence the exception
        carries the partial ``Result`` as ``.result``. A duration that is not a positive finite number
        of seconds within the schema's solver.duration range raises InputError("duration", ...).
        """
        sv = self.scenario.solver
        duration = sv.duration if duration is None else checked_duration("duration", duration)
        if progress is not None and not callable(progress):
            raise InputError("progress", f"must be a function of the fraction done, got {type(progress).__name__}")
        recorder = Recorder(sv.snapshot_interval)
        on_row = None if progress is None else (lambda k, n: progress(k / n) if k else None)

        def result() -> Result:
            out = recorder.outputs()
            return Result(time=out["time"], outputs=out, snapshot_times=np.array(recorder.snapshot_times),
                          snapshots=list(recorder.snapshots))
        try:
            record_run(self, duration, sv.output_interval, recorder, on_row)
        except (SolverDivergence, ReelInLimitError) as err:
            err.result = result()
            raise
        return result()

    # ----------------------------------------------------------------- state
    def checkpoint(self) -> dict:
        """In-memory copy of everything that determines the future (snapshot() as named arrays; an unset
        input as NaN), cheaper than get_state(); give it to rollback() to return to this state."""
        arrays = {}
        for key, value in self.snapshot().items():
            if value is None:           # payout_command, *_commanded: no input set
                value = np.nan if key == "payout_command" else np.full(3, np.nan)
            arrays[key] = np.array(value)
        return arrays

    def rollback(self, d: dict) -> None:
        """Return to a state taken by checkpoint() (or decoded from get_state())."""
        values = {}
        for key in self.snapshot():
            if key not in d and key in MATRIX_KEYS:     # (a state without a kept matrix: a fresh one)
                continue
            a = d[key]
            if a.ndim:
                value = None if key.endswith("_commanded") and np.isnan(a).any() else a.copy()
            else:
                value = int(a) if a.dtype.kind in "iu" else float(a)
                if key == "payout_command" and math.isnan(value):
                    value = None
            values[key] = value
        self.restore(values)

    def get_state(self) -> bytes:
        """Complete simulation state as bytes (numpy .npz, no pickle), tagged with a format, a version
        and the fingerprint of the scenario (validation.encode_state)."""
        return encode_state(self.checkpoint(), self.scenario)

    def set_state(self, blob: bytes) -> None:
        """Restore a state produced by get_state of a Simulation of the same scenario (run length and
        output intervals may differ). Format, version, scenario fingerprint, node count and shapes are
        checked before anything changes (never unpickled); InputError("state", ...) on a mismatch,
        with the simulation left as it was."""
        d = decode_state(blob, self)
        saved = self.checkpoint()
        try:
            self.rollback(d)
        except Exception as exc:   # a state the checks let through but this build cannot use
            self.rollback(saved)
            raise InputError("state", f"does not fit this simulation ({type(exc).__name__}: {exc})") from None


def warm_up() -> float:
    """Compile the numba kernels (the model evaluation and the implicit step), or load them from their
    cache, by one step of a small simulation; returns the seconds taken (0 without numba). `make`
    runs it after installing, so that the first simulation starts at once."""
    if not kernels.ENABLED:
        return 0.0
    sc = load_scenario({"cable": {"length": 10.0, "diameter": 0.01, "mass_per_length": 0.3, "EA": 1e5,
                                  "EI": 1.0, "elements": 3},
                        "top": {"type": "prescribed", "position": [0.0, 0.0, 0.0]}, "bottom": {"type": "free"},
                        "solver": {"dt": 0.1}})
    start = time.perf_counter()
    Simulation(sc, compiled=True).step(0.1)
    return time.perf_counter() - start
