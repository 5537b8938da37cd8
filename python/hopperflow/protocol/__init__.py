"""The paper's protocol on the engine: pour, settle, open, flow, and jam detection.

Landry & Grest prepare the hopper "by pouring particles into the top of the container with
aperture radius r_f = d and a plate at the bottom to prevent the exit of particles. After the
packing is formed, the plate is removed and the aperture widened to the desired radius. All
measurements are taken after the system has cycled particles through at least once and is in
a steady state." Here, on ``hopperflow._core.Simulation``:

1. **pour** (:meth:`HopperRun.pour`): the hopper wall with the aperture at ``r_f_pour`` and a
   plate at z = 0 facing up, gravity along -z, the box periodic in z with the aperture at z = 0
   and the top at z = height. Every ``pour_interval`` a batch of at most ``pour_rate *
   pour_interval`` grains goes in at random non-overlapping positions, at solid fraction
   ``pour_fill``, in the band z in [max(height - pour_band, z_top_grain + d_max), height - 1 -
   r_max] of the cylinder, i.e. above every grain present and 1 d below the top (so that no
   grain touches the periodic image of the grains on the plate), falling at ``pour_speed``.
2. **settle** (:meth:`HopperRun.settle`): run until the kinetic energy per grain is below
   ``settle_ke`` (checked every ``settle_interval``), or ``settle_max_time`` has passed.
3. **open** (:meth:`HopperRun.open`): remove the plate and replace the hopper wall by one with
   the aperture ``r_f`` (>= r_f_pour, so the new cone lies outside the old one and touches no
   grain). The unwrapped heights of all grains are recorded: the aperture count starts here.
4. **flow** (:meth:`HopperRun.flow`): every ``sample_interval`` the grains through the aperture
   are counted. A grain has gone through once more each time its unwrapped height (position
   plus image counter times the box height, so the engine's wrapping at neighbor rebuilds does
   not matter) falls below z = -d_max + k * height for an integer k, i.e. one grain diameter
   below the aperture plane, from where it cannot touch the wall again or come back.
   The flow stops when the criterion is met and ``measure_time`` more has run, when
   ``run_time`` has passed since the opening, or at a jam.

   - criterion ``"cycled"``: every grain has gone through at least once;
   - ``"steady"``: over the last ``steady_windows`` consecutive windows of ``steady_window``
     (none of them the first window after the opening, which holds the start-up transient),
     each window's flow rate is within ``max(steady_tolerance, 2 / sqrt(mean count per
     window))`` (relative) of their mean: the tolerance is never below twice the relative
     Poisson noise of a window's count, and a mean below 10 grains per window is never steady;
   - ``"both"``: both (the paper's condition);
   - ``"stationary"``: the ``"steady"`` condition, and over the same windows the funnel's state
     is stationary: its grain count, its contacts per grain and the mean normal force of its
     grain-grain contacts (sampled every ``sample_interval``) have window means whose spread
     (largest minus smallest) is within ``steady_tolerance`` of their mean, or within twice the
     standard error of a window mean where that is larger.

   Why "stationary" suffices for the funnel's measurements (P(f), P(i), collisions, profiles):
   they are time averages over the grains and contacts inside the funnel, so what they need is
   that the funnel's state is drawn from the same distribution all through the measurement
   window, not that every grain of the hopper has been through the aperture. A grain that has
   never left carries the memory of the pour only while it sits in the packing above; in the
   recirculating hopper the column above the funnel keeps its height, so once the outflow and
   the funnel's density, coordination and force scale have stopped changing, a window measures
   the steady state. "cycled" costs N / (flow rate), thousands of tau at narrow apertures of
   the paper's 40000-grain hopper; "stationary" costs the ``steady_windows + 1`` windows. The
   times at which every criterion is first met are recorded (``RunState.events``,
   ``result.json``'s ``events``) whichever one the run uses, so a measurement can start at
   another criterion than the run's (``hopperflow.measure.Window.at_event``), which is how
   ``reproduce`` checks "stationary" against full cycling where cycling is affordable.
5. **jam**: no grain through the aperture for ``jam_window`` (since the last one, or since the
   opening): the flow is reported as jammed, with the jam time = the time of the last passage
   after the opening (0 if none went through).

A settled packing is a checkpoint (:meth:`HopperRun.save_packing`); :func:`prepare_packing`
makes one once per packing-relevant scenario and :func:`sweep` reuses it for every r_f. A run
can also start from a LAMMPS data file of a settled pour (:meth:`HopperRun.from_lammps_data`,
e.g. ``shared/reference/hopper_settled_N40000.data``) and resume from any checkpoint
(:meth:`HopperRun.resume`). Progress goes to a callback as :class:`Progress` records.

Observers
---------
A run calls observers (after HOOMD's operations with triggers) while it runs, without changing
it: a run with observers is bitwise the run without them. An :class:`Observer` has a
:class:`Trigger` and is called as ``observer(sim, run_state)``, ``sim`` the
``hopperflow._core.Simulation`` and ``run_state`` a :class:`RunState`::

    from hopperflow.protocol import HopperRun, Observer, Trigger

    def profile(sim, st):          # st.phase, st.time, st.step, st.time_since_open, ...
        if st.measuring:           # after the flow criterion: st.measure_start, st.criterion_time
            v = sim.get("v"); ...

    run = HopperRun.new(sc, observers=[
        Observer(profile, every_time=1.0, phases=("flow",)),           # every 1 tau of flow
        Observer(log, Trigger(every_steps=1000, phases=("pour", "settle"))),
        Observer(final, phases=("flow",), at_end=True),                # once, at the end of flow
        Observer(begin, phases=("flow",), at_criterion=True),          # once, when measuring starts
    ])
    run.add_observer(Observer(rates, every_time=0.5, phases="flow", after_criterion=True))
    run.run()

- **When**: every ``every_steps`` steps or every ``every_time`` tau (a whole number of steps,
  ``round(every_time / dt)``, at least 1), counted from the step at which the phase began, in
  the phases ``phases`` (default: all of ``PHASES`` that take steps: pour, settle, flow); in the
  flow phase that is at ``k * every_time`` after the opening, k = 1, 2, ... Events:
  ``at_start`` (the phase begins; for the pour: after its first batch, when the simulation
  exists), ``at_end`` (it ends), ``at_criterion`` (the flow criterion is met);
  ``after_criterion=True`` keeps only the periodic calls of the measurement interval. The
  protocol runs in chunks (``sample_interval`` in the flow); the engine stops exactly at every
  step an observer is due. At a step where a chunk ends, observers are called after the
  protocol's own bookkeeping of that step (the aperture count, the criterion), so
  ``run_state.measuring`` is already true at the step the criterion is met.
- **What they see**: :class:`RunState`: ``phase``, ``event`` ("step", "start", "end",
  "criterion"), ``step``, ``time``, ``phase_time``, ``phase_start_time``/``_step``,
  ``open_time``, ``time_since_open``, ``criterion_time`` (since the opening), ``measure_start``
  (absolute time at which measurement starts: the ``steady``/``cycled`` criterion time),
  ``measuring``, ``n_through``, ``n_cycled``, ``passages()`` (per grain), ``samples``, ``tracer``
  (per grain tag), ``scenario``, ``folder``, ``flow_result`` and ``run`` (the :class:`HopperRun`).
- **Lifecycle** (override in a subclass): ``attach(run_state)`` before the first call (after a
  resume, at the checkpoint's step: drop what was written after it), ``on_checkpoint(run_state,
  path)`` after each checkpoint, ``detach(run_state)`` when :meth:`HopperRun.run` returns or is
  interrupted (or at :meth:`HopperRun.close`). Observers keep no state in checkpoints; a resumed
  run calls them at the same steps as the uninterrupted one would have from there on.
- **Built in**: with an output folder, the writers of :mod:`hopperflow.output` (the time series
  ``timeseries.h5`` and the snapshots in ``frames/``) are the first observers
  (``outputs=False`` leaves them out).

Stopping and resuming: :meth:`HopperRun.request_stop` (the CLI calls it on Ctrl-C; an observer
may call ``run_state.run.request_stop()``) or ``stop_at_step`` stop the run within about 0.2 s
of wall time, mid-chunk if need be, write a checkpoint and raise :class:`RunInterrupted`;
:meth:`HopperRun.resume` continues bitwise as if uninterrupted.

The package's modules, each importing only those above it: :mod:`.results` (phases, progress
records, results), :mod:`.build` (the simulation, the walls, the packing key, the aperture
count), :mod:`.observers` (triggers, observers, the run state), :mod:`.counting` (the flow's
count, criteria and records), :mod:`.run` (:class:`HopperRun`) and :mod:`.sweep`.
"""

from hopperflow.protocol.build import build_simulation, packing_key, packing_path, passages, tracer_band
from hopperflow.protocol.observers import Observer, RunInterrupted, RunState, Trigger
from hopperflow.protocol.results import (
    CRITERIA,
    PHASES,
    STEADY_MIN_COUNT,
    FlowResult,
    PourResult,
    Progress,
    ProgressCallback,
    RunResult,
    SettleResult,
)
from hopperflow.protocol.run import HopperRun
from hopperflow.protocol.sweep import prepare_packing, sweep

__all__ = [
    "CRITERIA",
    "PHASES",
    "STEADY_MIN_COUNT",
    "FlowResult",
    "HopperRun",
    "Observer",
    "PourResult",
    "Progress",
    "ProgressCallback",
    "RunInterrupted",
    "RunResult",
    "RunState",
    "SettleResult",
    "Trigger",
    "build_simulation",
    "packing_key",
    "packing_path",
    "passages",
    "prepare_packing",
    "sweep",
    "tracer_band",
]
