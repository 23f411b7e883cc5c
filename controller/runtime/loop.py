"""The real-time loop: a fixed-rate runner around plant, estimator, phase, controller, safety.

Each tick, in the order of the block diagram::

    read plant -> estimate -> phase -> controller -> safety -> write plant -> publish

* **Timing.** Deadlines are absolute (``t0 + k T``), never "sleep one period", so jitter does
  not accumulate. The clock is injected (:mod:`controller.runtime.timing`: a ``Clock``):
  ``MonotonicClock`` sleeps until ``spin_s`` before the deadline and then spins (plain
  sleeping overshoots by tens of microseconds), ``ManualClock`` makes tests instant.
  ``Pacer`` counts a *miss* when a tick's work ends after the next deadline and *skips*
  deadlines that have already passed (it runs the newest one instead of bursting to catch
  up); lateness (wake-up minus deadline) goes into a 1 µs histogram, so p50/p99 cost nothing
  per tick.
* **GC.** :meth:`RealTimeLoop.start` collects and freezes the heap before the plant comes
  up, and :meth:`RealTimeLoop.run` disables the cyclic collector while ticking; reference
  counting still frees the tick's arrays (the tick creates no cycles). It collects again
  once the session has ended.
* **Blocks.** The plant is a :class:`~controller.runtime.plant.Plant`; the estimator (optional) any
  object with ``reset(q, qd)`` and ``update(q, qd, tau_robot, dt) -> (3,)`` (e.g.
  ``controller.estimation.registry.make_estimator``, imported by name only when asked for); the phase
  stage any :class:`PhaseStage`, by default the schedule of ``setup.schedule``
  (:func:`~controller.runtime.schedule.make_schedule`: the whole gait cycle, or swing phases
  back to back as the seed's simulator). In a stance tick the controller is not asked: the
  loop applies its *stance policy* (a controller's ``stance_torque(state, reference, dt)``
  where it has one; none of the seed's has: transparent, zero torque), and the tick is no
  part of the step's record; the controller any :class:`~controller.control.base.Controller`; the safety
  supervisor :class:`~controller.runtime.safety.SafetySupervisor`.
* **Process.** :class:`controller.runtime.loop_process.LoopProcess` runs a loop in its own
  process, with a command channel and a shared-memory state channel.

:func:`controller.sim.through_loop.simulate_through_loop` runs a whole simulated session
through this loop (any plant, no pacing).
"""

from __future__ import annotations

import faulthandler
import gc
import inspect
import logging
import math
import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.control.base import ControlContext, Controller, controller_class, make_controller
from controller.errors import ConfigError, ExotutorError
from controller.model.gait import ReferenceSample
from controller.runtime.commands import (
    Command,
    CommandReply,
    EStop,
    GetStatus,
    LoopStatus,
    Pause,
    ResetSafety,
    Resume,
    RunState,
    SetAssistance,
    SetControllerParams,
    SetWeights,
    Start,
    Stop,
)
from controller.runtime.growth import GrowthLimiter
from controller.runtime.plant import (
    Plant,
    PlantError,
    PlantFaultError,
    PlantMeasurement,
    PlantTimeoutError,
)
from controller.runtime.safety import SafetyEvent, SafetyLimits, SafetySupervisor
from controller.runtime.safety_block import SafetyBlock
from controller.runtime.schedule import PhaseSample, PhaseStage, make_schedule
from controller.runtime.step_planner import StepPlanner, plans_steps
from controller.runtime.telemetry import TelemetryFrame, driver_code
from controller.runtime.timing import Clock, MonotonicClock, Pacer, TimingSummary
from controller.system.setup import SimulationSetup
from controller.types import JointState, StepRecord

LOG = logging.getLogger(__name__)

REARM_RAMP_S = 2.0
"""How long assistance takes to ramp back in from zero at a Resume, s (the loop's default; the
dashboard's messages say it)."""


def make_estimator_stage(kind: str, model: Any) -> Any:
    """A patient-torque estimator by name (its module is imported only now).

    Raises:
        ConfigError: an unknown kind.
    """
    from controller.estimation.registry import make_estimator

    return make_estimator(kind, model)


STALL_DUMP_ENV = "EXOTUTOR_LOOP_STALL_DUMP_MS"
"""Diagnosis: where a tick and its command poll take longer than this many ms, every thread's
stack goes to stderr (``faulthandler``, which needs no GIL): what the loop was waiting for."""


def stall_dump_s() -> float:
    """:data:`STALL_DUMP_ENV` in seconds (0: off)."""
    try:
        return max(0.0, float(os.environ.get(STALL_DUMP_ENV, "0")) / 1000.0)
    except ValueError:
        return 0.0


class RealTimeLoop:
    """One session: plant, blocks and the fixed-rate schedule, in the calling thread.

    Args:
        plant: the plant (not started yet).
        controller: the controller (``attach``-ed here).
        setup: the system description (leg model, gait reference, exoskeleton, rate).
        safety: limits (the supervisor then warns beyond the range of ``setup.gait``) or a
            ready supervisor.
        clock: monotonic clock with ``sleep_until`` (default :class:`MonotonicClock`).
        estimator: optional patient-torque estimator (None: NaN estimate in telemetry).
        phase: phase stage (default :func:`make_schedule` of ``setup``).
        publish: called with each tick's :class:`~controller.runtime.telemetry.TelemetryFrame`.
        on_event: called with each :class:`~controller.runtime.safety.SafetyEvent`.
        on_step: called with each finished step's :class:`~controller.types.StepRecord`
            (after the controller's ``end_step``): the server estimates the patient's
            impedance from it in another process.
        controller_params: the parameters ``controller`` was built with (for updates).
        safety_block: the e-stop word the parent writes (read every tick before the
            controller runs; None: e-stops come as :class:`EStop` commands only).
        rearm_ramp_s: at every Resume (after a pause, an e-stop or a safety stop) assistance
            ramps in from zero over this long, s (never a torque step).
        plan_steps_off_tick: a controller's heavy between-steps work (the per-step
            optimum's fit and SLSQP) runs on a thread, put in force at the first tick boundary
            after it is done (:mod:`controller.runtime.step_planner`); False: in the tick that
            ends the step (offline runs, whose results must not depend on the machine).
    """

    def __init__(
        self,
        plant: Plant,
        controller: Controller,
        setup: SimulationSetup,
        *,
        safety: SafetyLimits | SafetySupervisor | None = None,
        clock: Clock | None = None,
        estimator: Any | None = None,
        phase: PhaseStage | None = None,
        publish: Callable[[TelemetryFrame], None] | None = None,
        on_event: Callable[[SafetyEvent], None] | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
        controller_params: Mapping[str, Any] | None = None,
        safety_block: SafetyBlock | None = None,
        rearm_ramp_s: float = REARM_RAMP_S,
        plan_steps_off_tick: bool = False,
    ) -> None:
        self.plant = plant
        self._planner = StepPlanner() if plan_steps_off_tick else None
        self.safety_block = safety_block
        self.rearm_ramp_s = rearm_ramp_s
        self.setup = setup
        self.dt_s = setup.dt_s
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.context = ControlContext(setup.leg_model(), setup.gait, setup.exoskeleton, setup.dt_s)
        self.phase: PhaseStage = phase if phase is not None else make_schedule(setup)
        if isinstance(safety, SafetySupervisor):
            self.safety = safety
        else:
            limits = safety if safety is not None else SafetyLimits(setup.torque_limit_nm)
            # ROM warnings against the patient's own reference gait, not Table 1 alone
            self.safety = SafetySupervisor.for_gait(
                limits, setup.exoskeleton, setup.dt_s, setup.gait
            )
        lim = self.safety.limits
        self.growth = (
            GrowthLimiter(
                self.dt_s,
                getattr(self.phase, "ticks_per_cycle", self.phase.ticks_per_step),
                lim.torque_growth_nm_per_s,
                lim.stiffness_growth_nm_per_rad_s or math.inf,
                lim.torque_limit_nm,
                lim.stiffness_limit_nm_per_rad,
            )
            if lim.torque_growth_nm_per_s is not None
            else None
        )
        self.estimator = estimator
        self._publish = publish
        self._on_event = on_event
        self._on_step = on_step
        self._active = setup.exoskeleton.active_mask
        self.pacer = Pacer(self.dt_s, self.clock)
        self.run_state = RunState.IDLE
        self.controller_params = dict(controller_params or {})
        self._set_controller(controller)
        self.tick_index = 0
        self.step_index = 0
        self._first: PlantMeasurement | None = None
        self._last_state: JointState | None = None
        self._output = np.zeros(3)
        self._last_stiffness = np.zeros(3)
        self._write_error: tuple[str, str] | None = None
        self._plant_faulted = False
        self._nan3 = np.full(3, np.nan)
        self._zeros3 = np.zeros(3)
        n = self.phase.ticks_per_step
        self._rec = {k: np.zeros((n, 3)) for k in ("q", "qd", "q_d", "tau")}
        self._rec_phase = np.zeros(n)
        self._rec_sub = np.zeros(n, dtype=np.int8)
        self._rec_t = np.zeros(n)
        self.events: list[SafetyEvent] = []
        self.assistance_scale = 1.0
        self._assistance_target = 1.0
        self._assistance_per_tick = math.inf

    # -- controller management -------------------------------------------------------------

    def _set_controller(self, controller: Controller) -> None:
        controller.attach(self.context)
        self.controller = controller

    def _update_controller(self, params: Mapping[str, Any], kind: str | None = None) -> str:
        """Apply new parameters between ticks.

        Parameters the controller takes live (its ``live_parameters``: the MPC's weights and
        limits) go through ``set_parameters`` and its learned state stays. Anything else
        rebuilds the controller; a rebuild of the same kind starts from the stiffness in
        force, so changing, say, the MPC's estimator does not make the stiffness jump.

        Raises:
            ConfigError: a parameter the controller does not take or accept (the old one stays).
        """
        kind = kind or self.controller.kind
        same = kind == self.controller.kind
        live: frozenset[str] = getattr(self.controller, "live_parameters", frozenset())
        if same and params and set(params) <= live:
            self.controller.set_parameters(**params)  # type: ignore[attr-defined]
            self.controller_params.update(params)
            return f"controller {kind!r}: {', '.join(sorted(params))} updated"
        merged = {**(self.controller_params if same else {}), **params}
        if same and "stiffness_nm_per_rad" not in params and self._takes_stiffness(kind):
            merged["stiffness_nm_per_rad"] = self.controller.stiffness_nm_per_rad.tolist()
        new = make_controller(kind, merged)
        self._set_controller(new)
        new.reset()
        new.begin_step(self.step_index)
        self.controller_params = merged
        return f"controller {kind!r} rebuilt with {', '.join(sorted(merged)) or 'defaults'}"

    @staticmethod
    def _takes_stiffness(kind: str) -> bool:
        return "stiffness_nm_per_rad" in inspect.signature(controller_class(kind)).parameters

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Bring the plant up (zero torque) and arm the schedule.

        Raises:
            PlantError: the plant did not come up (it is stopped again).
        """
        if self.run_state is not RunState.IDLE:
            raise ExotutorError(f"loop: cannot start from {self.run_state.value}")
        self.controller.reset()
        self.phase.reset()
        gc.collect()  # before the plant is up: a collection can take 0.1 s
        gc.freeze()
        self._first = self.plant.start()
        self.run_state = RunState.RUNNING

    def stop(self, finished: bool = False) -> None:
        """Zero torque and stop the plant (idempotent)."""
        self.plant.stop()
        if self._planner is not None:
            self._planner.close()
            self._planner = None
        if self.run_state is not RunState.STOPPED:
            self.run_state = RunState.FINISHED if finished else RunState.STOPPED

    def run(
        self,
        ticks: int | None = None,
        poll: Callable[[], None] | None = None,
    ) -> TimingSummary:
        """Tick at the fixed rate until ``ticks`` more ticks are done or the loop stops.

        ``poll`` runs after each tick's work, in its slack (the loop process reads its
        command channel there), so a command takes effect at the next tick.
        """
        if self.run_state is RunState.IDLE:
            self.start()
        was_enabled = gc.isenabled()
        gc.disable()
        stall_s = stall_dump_s() if isinstance(self.clock, MonotonicClock) else 0.0
        self.pacer.start()  # deadlines count from here, after the collection
        done = 0
        try:
            while ticks is None or done < ticks:
                if self.run_state not in (RunState.RUNNING, RunState.PAUSED):
                    break
                self.pacer.wait()
                if stall_s:  # the profile of a stall: every thread's stack, from C
                    faulthandler.dump_traceback_later(stall_s, exit=False)
                self.tick()
                done += 1
                self.pacer.end_tick()
                if poll is not None:
                    poll()
                if stall_s:
                    faulthandler.cancel_dump_traceback_later()
        finally:
            if was_enabled:
                gc.enable()
            if self.run_state not in (RunState.RUNNING, RunState.PAUSED):
                gc.unfreeze()
                gc.collect()
        return TimingSummary.of(self.pacer)

    # -- the tick ------------------------------------------------------------------------------

    def _read(self) -> tuple[PlantMeasurement | None, tuple[str, str] | None]:
        if self.tick_index == 0 and self._first is not None:
            return self._first, None
        try:
            return self.plant.read(), None
        except PlantTimeoutError:
            return None, None  # counted by the supervisor as a missing measurement
        except PlantFaultError as err:
            self._plant_faulted = True
            return None, ("drive_fault", str(err))
        except PlantError as err:
            self._plant_faulted = True
            return None, ("connection_lost", str(err))

    def tick(self) -> TelemetryFrame:
        """One tick, now: read, estimate, phase, control, supervise, write, publish."""
        k = self.tick_index
        t_s = k * self.dt_s
        block = self.safety_block
        if block is not None and (block.pending or (block.estop and not self.safety.estop_latched)):
            self._follow_safety_block(k, t_s)
        if self._planner is not None:
            self._planner.apply_ready(self.controller)
        measurement, fault = self._read()
        if fault is None and self._write_error is not None:
            fault, self._write_error = self._write_error, None
        state = measurement.state if measurement is not None else None
        phase = self.phase.update(k, state, self.dt_s)
        self.step_index = phase.step
        stance = phase.stance
        if phase.tick == 0:
            self.controller.begin_step(phase.step)
        estimate = self._nan3 if stance else self._estimate(phase, measurement)
        ref = phase.reference
        command = np.zeros(3)
        self._ramp_assistance(stance)
        if state is None:
            command = self._output  # hold, as the drive does, until the supervisor stops it
        elif stance:
            command = self._stance_command(state, ref)
        elif self.run_state is RunState.RUNNING and not self.safety.stopped:
            try:
                command = np.asarray(self.controller.step(state, ref, self.dt_s), dtype=float)
                command = command * self.assistance_scale
            except Exception as err:  # a controller bug must not take the loop down
                LOG.exception("controller %s failed", self.controller.kind)
                fault = fault or ("controller_error", f"controller {self.controller.kind!r}: {err}")
                command = np.zeros(3)
        assisting = self.assisting and not stance
        stiffness = np.where(
            self._active & assisting,
            self.controller.stiffness_nm_per_rad * self.assistance_scale,
            0.0,
        )
        if self.growth is not None:
            command, stiffness = self.growth.limit(t_s, command, stiffness)
        self._last_stiffness = stiffness
        # Staleness is a duration: the deadline this tick belongs to, skipped ones included
        # (a tick late by less than a period changes nothing; a stall counts only if the
        # measurement after it is missing too).
        now = t_s + self.pacer.skipped * self.dt_s
        out = self.safety.check(k, t_s, state, command, stiffness, fault, now)
        if self.growth is not None:
            self.growth.observe(out.command_nm)
        for event in out.events:
            self._event(event)
        if self.safety.stopped and self.run_state is RunState.RUNNING:
            # Re-arm: a stop (the e-stop included) leaves the session paused; assistance comes
            # back only when someone presses Resume, and then through the ramp.
            self.run_state = RunState.PAUSED
            self._last_stiffness = np.zeros(3)
        self._output = out.command_nm
        try:
            self.plant.write(out.command_nm)
        except PlantError as err:
            self._write_error = ("connection_lost", f"torque not sent: {err}")
            self._plant_faulted = True
        if not stance:
            self._record(phase, t_s, state, ref, measurement)
        frame = TelemetryFrame(
            t_s=t_s,
            step=phase.step,
            tick=phase.tick,
            phase=ref.phase,
            subphase=ref.subphase,
            q_rad=state.q_rad if state is not None else self._nan3,
            q_desired_rad=ref.q_rad,
            qd_rad_s=state.qd_rad_s if state is not None else self._nan3,
            tau_command_nm=out.command_nm,
            tau_robot_nm=measurement.tau_nm if measurement is not None else self._nan3,
            tau_user_estimate_nm=estimate,
            robot_stiffness_nm_per_rad=stiffness,
            robot_damping_nms_per_rad=np.where(
                self._active & assisting,
                getattr(self.controller, "damping_nms_per_rad", np.zeros(3)),
                0.0,
            ),
            stiffness_driver=np.where(
                self._active, driver_code(getattr(self.controller, "explanation", None)), 0.0
            )
            if assisting
            else self._zeros3,
        )
        if self._publish is not None:
            self._publish(frame)
        self.tick_index = k + 1
        return frame

    def _stance_command(self, state: JointState, ref: ReferenceSample) -> NDArray[np.float64]:
        """The controller's stance policy: its ``stance_torque`` if it has one, else
        transparent (zero torque). Never while paused or stopped."""
        policy = getattr(self.controller, "stance_torque", None)
        if policy is None or not self.assisting:
            return np.zeros(3)
        try:
            return np.asarray(policy(state, ref, self.dt_s), dtype=float) * self.assistance_scale
        except Exception:  # as a controller's step: never take the loop down
            LOG.exception("controller %s failed in stance", self.controller.kind)
            return np.zeros(3)

    def _follow_safety_block(self, tick: int, t_s: float) -> None:
        """Act on the parent's e-stop word: latch from this tick, or release into a ramp.

        The word is a level (latched whenever it reads 1) and its release an edge (a new
        generation reading 0); the generation is read before the word, the order the parent
        writes them in reverse (:mod:`controller.runtime.safety_block`).
        """
        block = self.safety_block
        assert block is not None
        pending = block.pending
        generation = block.generation
        latched = block.estop
        if latched:
            if not self.safety.estop_latched:
                self._event(self.safety.estop(tick, t_s))
        elif pending and self.safety.estop_latched:
            # The session stays paused (it paused at the e-stop): Resume brings assistance in.
            self._event(self.safety.clear_estop(tick, t_s))
        if pending:
            block.acknowledge(generation, tick, latched)

    @property
    def assisting(self) -> bool:
        """Whether the controller's torque reaches the joints this tick (running, no stop)."""
        return self.run_state is RunState.RUNNING and not self.safety.stopped

    def _ramp_assistance(self, stance: bool = False) -> None:
        """One tick of the assistance ramp. A rise waits through stance, where the robot is
        transparent: it counts assisted (swing) time, so help resumed in stance comes in
        from zero at the next toe-off, not at the share the stance's ticks would have
        reached. A fall never waits."""
        gap = self._assistance_target - self.assistance_scale
        if stance and gap > 0.0:
            return
        if abs(gap) <= self._assistance_per_tick:
            self.assistance_scale = self._assistance_target
        else:
            self.assistance_scale += math.copysign(self._assistance_per_tick, gap)

    def _estimate(self, phase: PhaseSample, m: PlantMeasurement | None) -> NDArray[np.float64]:
        if self.estimator is None or m is None:
            return self._nan3
        q, qd = m.state.q_rad, m.state.qd_rad_s
        try:
            if phase.tick == 0:
                self.estimator.reset(q, qd)
                return self._nan3
            tau = m.tau_nm + self.setup.exoskeleton.passive_torque(q, qd)
            return np.asarray(self.estimator.update(q, qd, tau, self.dt_s), dtype=float)
        except Exception:  # the estimate is telemetry only: never stop the loop for it
            LOG.exception("estimator failed")
            return self._nan3

    def _record(
        self,
        phase: PhaseSample,
        t_s: float,
        state: JointState | None,
        ref: ReferenceSample,
        m: PlantMeasurement | None,
    ) -> None:
        """Keep the step's measured signals; hand them to the controller at heel strike."""
        i = phase.tick
        if state is not None:
            self._last_state = state
        last = self._last_state
        rec = self._rec
        if last is not None:
            rec["q"][i] = last.q_rad
            rec["qd"][i] = last.qd_rad_s
        rec["q_d"][i] = ref.q_rad
        # StepRecord convention (as the simulator's): tau_robot[i] is the torque at the joints
        # over the tick that *starts* at sample i, passive springs included. A measurement
        # reports the tick that just ended, so it fills the previous row; this row holds the
        # command until the next sample says what was delivered.
        passive = self.setup.exoskeleton.passive_torque
        if i > 0 and m is not None:
            rec["tau"][i - 1] = m.tau_nm + passive(rec["q"][i - 1], rec["qd"][i - 1])
        if last is not None:
            rec["tau"][i] = self._output + passive(last.q_rad, last.qd_rad_s)
        else:
            rec["tau"][i] = self._output
        self._rec_phase[i] = ref.phase
        self._rec_sub[i] = ref.subphase
        self._rec_t[i] = t_s
        if phase.last_tick:
            record = StepRecord(
                index=phase.step,
                t_s=self._rec_t.copy(),
                phase=self._rec_phase.copy(),
                subphase=self._rec_sub.copy(),
                q_rad=rec["q"].copy(),
                qd_rad_s=rec["qd"].copy(),
                q_desired_rad=rec["q_d"].copy(),
                tau_robot_nm=rec["tau"].copy(),
            )
            if self._planner is not None and plans_steps(self.controller):
                self._planner.submit(self.controller, record)
            else:
                try:
                    self.controller.end_step(record)
                except Exception:
                    LOG.exception("controller %s failed at the end of a step", self.controller.kind)
            if self._on_step is not None:
                self._on_step(record)

    def _event(self, event: SafetyEvent) -> None:
        self.events.append(event)
        if event.stops or event.kind == "reset":
            LOG.warning("safety: %s %s %s", event.kind, event.joint, event.message)
        if self._on_event is not None:
            self._on_event(event)

    # -- commands ----------------------------------------------------------------------------------

    def status(self, percentiles: bool = True) -> LoopStatus:
        h = self.pacer.lateness
        return LoopStatus(
            run_state=self.run_state.value,
            safety_state=self.safety.state,
            tick=self.tick_index,
            step=self.step_index,
            misses=self.pacer.misses,
            skipped=self.pacer.skipped,
            lateness_p50_us=h.percentile_us(50.0) if percentiles else math.nan,
            lateness_p99_us=h.percentile_us(99.0) if percentiles else math.nan,
            lateness_max_us=h.max_s * 1e6,
            controller=self.controller.kind,
            controller_params=dict(self.controller_params),
            assistance_scale=self.assistance_scale if self.assisting else 0.0,
        )

    def handle(self, command: Command) -> CommandReply:
        """Validate and apply one command between ticks; never raises."""
        try:
            message = self._apply(command)
        except (ExotutorError, ValueError, TypeError) as err:
            return CommandReply(False, f"{command.name} refused: {err}", self.status())
        return CommandReply(True, message, self.status())

    def _apply(self, command: Command) -> str:
        state = self.run_state
        t_s = self.tick_index * self.dt_s
        if isinstance(command, GetStatus):
            return "status"
        if isinstance(command, Start):
            self.start()
            return "started"
        if isinstance(command, EStop):
            self._event(self.safety.estop(self.tick_index, t_s))
            return "e-stop latched: zero torque"
        if isinstance(command, ResetSafety):
            if self._plant_faulted and self.plant.running:
                self.plant.recover()
                self._plant_faulted = False
            keep = self.safety_block is not None and self.safety_block.estop
            self._event(self.safety.reset(self.tick_index, t_s, keep_estop=keep))
            return "safety reset" + (" (the e-stop stays latched)" if keep else "")
        if isinstance(command, Stop):
            self.stop()
            return "stopped"
        if isinstance(command, Pause):
            if state is not RunState.RUNNING:
                raise ExotutorError(f"cannot pause: the loop is {state.value}")
            self.run_state = RunState.PAUSED
            return "paused: zero torque"
        if isinstance(command, Resume):
            if state is not RunState.PAUSED:
                raise ExotutorError(f"cannot resume: the loop is {state.value}")
            if self.safety.estop_latched:
                raise ExotutorError("cannot resume: the e-stop is latched (reset it first)")
            if self.safety.stopped:
                raise ExotutorError(
                    f"cannot resume: stopped by safety ({self.safety.stop_kinds}); "
                    "reset this session's safety stop first"
                )
            self.run_state = RunState.RUNNING
            self.assistance_scale = 0.0  # from zero, whatever the torque was before
            self._set_assistance(self._assistance_target, self.rearm_ramp_s)
            return f"resumed: assistance ramping in over {self.rearm_ramp_s:g} s"
        if isinstance(command, SetWeights):
            for name, value in (("alpha", command.alpha), ("beta", command.beta)):
                if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                    raise ConfigError(f"controller.{name} = {value!r}: allowed range is >= 0")
            message = self._update_controller({"alpha": command.alpha, "beta": command.beta})
            self._changed_live(t_s)
            return message
        if isinstance(command, SetControllerParams):
            message = self._update_controller(dict(command.params), command.kind)
            self._changed_live(t_s)
            return message
        if isinstance(command, SetAssistance):
            return self._set_assistance(command.scale, command.ramp_s)
        raise ExotutorError(f"unknown command {command!r}")

    def _changed_live(self, t_s: float) -> None:
        """A live change took effect: assistance may grow only at the set rates from here."""
        if self.growth is not None:  # from what the joints got before the change
            self.growth.changed(t_s, self._last_stiffness)

    def _set_assistance(self, scale: float, ramp_s: float) -> str:
        if not (isinstance(scale, int | float) and 0.0 <= scale <= 1.0):
            raise ConfigError(f"assistance.scale = {scale!r}: allowed range is 0-1")
        if not (isinstance(ramp_s, int | float) and 0.0 <= ramp_s <= 600.0):
            raise ConfigError(f"assistance.ramp_s = {ramp_s!r}: allowed range is 0-600 s")
        self._assistance_target = float(scale)
        gap = abs(self._assistance_target - self.assistance_scale)
        ticks = ramp_s / self.dt_s
        self._assistance_per_tick = gap / ticks if ticks >= 1.0 and gap > 0.0 else math.inf
        return f"assistance ramping to {scale:g} over {ramp_s:g} s"
