"""The refueling state machine: link wait -> pre-contact -> docking -> contact -> hold, and
breakaway from any of them (thesis 2.9; issue 5).

Pure: :func:`step_phase` takes the previous :class:`PhaseState` and this step's
:class:`PhaseInputs` and returns the new state and a :class:`PhaseOutput` (phase, reasons,
log lines). :class:`PhaseMachine` is a thin stateful wrapper; :func:`phase_reference` gives
each phase's desired ``P_BR`` for :mod:`companion.guidance`.

Phases
------
``link_wait``
    No setpoints. Leaves for ``pre_contact`` once the link is up and the estimate healthy.
``pre_contact``
    Flies the eq 40 path from where it started to ``precontact_br_m`` in
    ``precontact_t_s``, then station-keeps. When ``P_BR`` has stayed within
    ``precontact_tolerance_m`` (per axis) of it for ``precontact_settle_s`` and docking is
    engaged (``auto_engage`` or the operator's ENGAGE), docking starts with
    ``P_BR_des(0) = P_BR(0)`` (eq 38).
``docking``
    The eq 37-42 path to ``P_BR = 0`` in ``t_f_s``. Contact when the receptacle is inside
    the refueling window (``|P_BR_i| <= window_m_i`` on every axis); breakaway if that has
    not happened ``docking_timeout_margin_s`` after ``t_f_s``.
``contact``
    Inside the window; ``hold`` once it has stayed inside for ``contact_confirm_s``.
``hold``
    ``P_BR_des = 0`` until something goes wrong or the operator breaks away.
``breakaway``
    The eq 40 path from where it started to ``breakaway_br_m`` (aft and below) in
    ``breakaway_t_s``; then, with ``auto_retry`` and everything healthy, ``pre_contact``
    again. The operator's RESET returns to ``link_wait``. Entered for an untrusted
    estimate (estimate loss, covariance), the path starts at the first trusted one; if
    the estimate is lost during the breakaway, the path is suspended and restarts there.

Breakaway causes (any of pre-contact, docking, contact, hold): link loss; estimate loss (no
valid fused estimate for ``estimate_timeout_s``, or no finite ``P_BR``); divergence of the
covariance (largest ``P_BR`` standard deviation above ``max_sigma_m``) or of the innovations
(normalized innovation squared above ``max_nis`` for ``divergence_s``); window exit
(contact or hold, outside ``window_m + window_hysteresis_m`` on some axis for
``window_exit_s``); docking timeout; the operator's BREAKAWAY. Hysteresis: every condition
that starts a phase must hold for its dwell time, and a window exit needs the extra margin.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.config import GuidanceSection
from companion.guidance import Reference, path_reference
from vision.geometry import FloatArray

__all__ = [
    "ACTIVE_PHASES",
    "Cause",
    "Command",
    "Phase",
    "PhaseError",
    "PhaseInputs",
    "PhaseMachine",
    "PhaseOutput",
    "PhaseParams",
    "PhaseState",
    "phase_reference",
    "step_phase",
    "window_contains",
]


class PhaseError(ValueError):
    """Bad state-machine input; the message carries the value."""


class Phase(enum.Enum):
    """Refueling phase."""

    LINK_WAIT = "link_wait"
    PRE_CONTACT = "pre_contact"
    DOCKING = "docking"
    CONTACT = "contact"
    HOLD = "hold"
    BREAKAWAY = "breakaway"


ACTIVE_PHASES = (Phase.PRE_CONTACT, Phase.DOCKING, Phase.CONTACT, Phase.HOLD)


class Cause(enum.Enum):
    """Why a breakaway started."""

    LINK_LOSS = "link_loss"
    ESTIMATE_LOSS = "estimate_loss"
    COVARIANCE = "covariance_divergence"
    INNOVATION = "innovation_divergence"
    WINDOW_EXIT = "window_exit"
    DOCKING_TIMEOUT = "docking_timeout"
    OPERATOR = "operator"


class Command(enum.Enum):
    """Operator commands."""

    ENGAGE = "engage"
    BREAKAWAY = "breakaway"
    RESET = "reset"


@dataclass(frozen=True)
class PhaseParams:
    """Thresholds and times (see the module docstring); metres, seconds, PRF vectors."""

    window_m: FloatArray
    window_hysteresis_m: float
    window_exit_s: float
    contact_confirm_s: float
    precontact_br_m: FloatArray
    precontact_t_s: float
    precontact_tolerance_m: float
    precontact_settle_s: float
    auto_engage: bool
    t_f_s: float
    docking_timeout_margin_s: float
    estimate_timeout_s: float
    max_sigma_m: float
    max_nis: float
    divergence_s: float
    breakaway_br_m: FloatArray
    breakaway_t_s: float
    auto_retry: bool

    @classmethod
    def from_config(cls, cfg: GuidanceSection) -> PhaseParams:
        """The parameters of ``[guidance]`` (already validated by the config loader)."""
        values = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cls)}
        for name in ("window_m", "precontact_br_m", "breakaway_br_m"):
            values[name] = np.asarray(values[name], dtype=np.float64)
        return cls(**values)


@dataclass(frozen=True)
class PhaseInputs:
    """One step's inputs.

    Attributes
    ----------
    time_s : float
        Autopilot time, s.
    link_ok : bool
        The autopilot link is up (heartbeats arriving).
    estimate_time_s : float or None
        Autopilot time of the last valid fused estimate; ``None``: none yet.
    BR_p : array_like, shape (3,), metres, PRF, or None
        Fused ``P_BR`` (eq 1).
    sigma_m : float
        Largest standard deviation of the ``P_BR`` estimate, m (from the EKF covariance).
    nis : float
        Normalized innovation squared of the latest EKF update; NaN when there was none.
    command : Command or None
        An operator command received this step.
    """

    time_s: float
    link_ok: bool
    estimate_time_s: float | None
    BR_p: FloatArray | None
    sigma_m: float
    nis: float = math.nan
    command: Command | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.time_s):
            raise PhaseError(f"time_s must be a finite autopilot time; got {self.time_s!r}")
        if self.BR_p is not None:
            b = np.asarray(self.BR_p, dtype=np.float64).reshape(-1)
            if b.shape != (3,):
                raise PhaseError(f"BR_p must have 3 components; got {self.BR_p!r}")
            object.__setattr__(self, "BR_p", b)
        if self.command is not None and not isinstance(self.command, Command):
            raise PhaseError(f"command must be a Command; got {self.command!r}")


@dataclass(frozen=True)
class PhaseState:
    """The machine's memory: phase, entry time and ``P_BR`` at entry, dwell timers."""

    phase: Phase = Phase.LINK_WAIT
    since_s: float = 0.0
    entry_BR_p: FloatArray | None = None
    dwell_since_s: float | None = None  # pre-contact settled / inside the window since
    outside_since_s: float | None = None  # outside window + hysteresis since
    nis_high_since_s: float | None = None
    engaged: bool = False
    attempts: int = 0
    causes: tuple[Cause, ...] = ()
    last_time_s: float | None = None


@dataclass(frozen=True)
class PhaseOutput:
    """One step's result.

    Attributes
    ----------
    phase, previous : Phase
    changed : bool
    reasons : tuple of str
        Why the phase changed (empty when it did not).
    causes : tuple of Cause
        Breakaway causes, when this step entered breakaway.
    reset_integral : bool
        The guidance should forget its error integral (entering pre-contact or breakaway).
    log : tuple of str
        Log lines: what happened, the values, what the machine did.
    """

    phase: Phase
    previous: Phase
    changed: bool
    reasons: tuple[str, ...]
    causes: tuple[Cause, ...]
    reset_integral: bool
    log: tuple[str, ...]


def _fmt(v: FloatArray | None) -> str:
    return "None" if v is None else str(np.round(v, 3).tolist())


#: Causes after which the estimate itself is not to be flown from.
_UNTRUSTED = (Cause.ESTIMATE_LOSS, Cause.COVARIANCE)


def _health(inp: PhaseInputs, p: PhaseParams, nis_since: float | None) -> list[tuple[Cause, str]]:
    """Breakaway causes other than the window and the docking timeout."""
    t = inp.time_s
    out: list[tuple[Cause, str]] = []
    if not inp.link_ok:
        out.append((Cause.LINK_LOSS, "autopilot link lost"))
    if inp.estimate_time_s is None:
        out.append((Cause.ESTIMATE_LOSS, "no fused estimate yet"))
    elif t - inp.estimate_time_s > p.estimate_timeout_s:
        age = t - inp.estimate_time_s
        out.append(
            (
                Cause.ESTIMATE_LOSS,
                f"fused estimate {age:.2f} s old (limit {p.estimate_timeout_s:g} s)",
            )
        )
    elif inp.BR_p is None or not np.all(np.isfinite(inp.BR_p)):
        out.append((Cause.ESTIMATE_LOSS, f"P_BR not finite ({inp.BR_p})"))
    if not (math.isfinite(inp.sigma_m) and inp.sigma_m <= p.max_sigma_m):
        out.append((Cause.COVARIANCE, f"P_BR sigma {inp.sigma_m:.3g} m above {p.max_sigma_m:g} m"))
    if nis_since is not None and t - nis_since >= p.divergence_s:
        out.append(
            (Cause.INNOVATION, f"NIS {inp.nis:.3g} above {p.max_nis:g} for {t - nis_since:.2f} s")
        )
    if inp.command is Command.BREAKAWAY:
        out.append((Cause.OPERATOR, "operator commanded breakaway"))
    return out


def _rebase(state: PhaseState, shift: float) -> PhaseState:
    def mv(x: float | None) -> float | None:
        return None if x is None else x + shift

    return dataclasses.replace(
        state,
        since_s=state.since_s + shift,
        dwell_since_s=mv(state.dwell_since_s),
        outside_since_s=mv(state.outside_since_s),
        nis_high_since_s=mv(state.nis_high_since_s),
        last_time_s=mv(state.last_time_s),
    )


def step_phase(
    state: PhaseState, inp: PhaseInputs, params: PhaseParams
) -> tuple[PhaseState, PhaseOutput]:
    """Advance the machine by one step (pure; see the module docstring for the rules)."""
    t = inp.time_s
    log: list[str] = []
    if state.last_time_s is not None and t < state.last_time_s:
        log.append(
            f"autopilot time went back from {state.last_time_s:.3f} s to {t:.3f} s; "
            "phase timers shifted with it"
        )
        state = _rebase(state, t - state.last_time_s)
    p = params
    BR = inp.BR_p
    BR_ok = BR is not None and bool(np.all(np.isfinite(BR)))
    # the innovation timer (NaN: no update this step, timer unchanged)
    nis_since = state.nis_high_since_s
    if math.isfinite(inp.nis):
        nis_since = (t if nis_since is None else nis_since) if inp.nis > p.max_nis else None
    engaged = state.engaged or inp.command is Command.ENGAGE
    if inp.command is Command.ENGAGE and not state.engaged:
        log.append("operator engaged docking")
    health = _health(inp, p, nis_since)
    phase = state.phase
    new = dataclasses.replace(state, nis_high_since_s=nis_since, engaged=engaged, last_time_s=t)
    reasons: list[str] = []
    causes: list[Cause] = []
    target: Phase | None = None
    entry_BR = BR.copy() if BR_ok and BR is not None else None

    inside = BR is not None and window_contains(BR, p.window_m)
    beyond = (
        BR is not None and BR_ok and not window_contains(BR, p.window_m + p.window_hysteresis_m)
    )

    if inp.command is Command.RESET:
        if phase is Phase.BREAKAWAY:
            target = Phase.LINK_WAIT
            reasons.append("operator reset after breakaway")
        else:
            log.append(f"operator reset ignored in phase {phase.value} (only after breakaway)")
    if target is None and phase is Phase.LINK_WAIT:
        if inp.command is Command.BREAKAWAY:
            log.append("operator breakaway ignored: no approach in progress")
        if not health:
            target = Phase.PRE_CONTACT
            reasons.append(f"link up and estimate healthy, P_BR = {_fmt(BR)} m")
    elif target is None and phase in ACTIVE_PHASES:
        for cause, why in health:
            causes.append(cause)
            reasons.append(why)
        # window exit, with hysteresis, in contact and hold
        outside_since = None
        if phase in (Phase.CONTACT, Phase.HOLD) and beyond:
            outside_since = t if state.outside_since_s is None else state.outside_since_s
            if t - outside_since >= p.window_exit_s:
                causes.append(Cause.WINDOW_EXIT)
                reasons.append(
                    f"receptacle out of the window: P_BR = {_fmt(BR)} m beyond "
                    f"{_fmt(p.window_m + p.window_hysteresis_m)} m for "
                    f"{t - outside_since:.2f} s"
                )
        new = dataclasses.replace(new, outside_since_s=outside_since)
        if phase is Phase.DOCKING and t - state.since_s > p.t_f_s + p.docking_timeout_margin_s:
            causes.append(Cause.DOCKING_TIMEOUT)
            reasons.append(
                f"no contact {t - state.since_s:.1f} s after docking started "
                f"(t_f {p.t_f_s:g} s + {p.docking_timeout_margin_s:g} s)"
            )
        if causes:
            target = Phase.BREAKAWAY
        elif phase is Phase.PRE_CONTACT and BR is not None:
            err = float(np.max(np.abs(BR - p.precontact_br_m)))
            path_done = t - state.since_s >= p.precontact_t_s
            if path_done and err <= p.precontact_tolerance_m:
                dwell = t if state.dwell_since_s is None else state.dwell_since_s
                new = dataclasses.replace(new, dwell_since_s=dwell)
                if t - dwell >= p.precontact_settle_s:
                    if p.auto_engage or engaged:
                        target = Phase.DOCKING
                        reasons.append(
                            f"settled at pre-contact (error {err:.2f} m for "
                            f"{t - dwell:.1f} s), P_BR(0) = {_fmt(BR)} m"
                        )
            else:
                new = dataclasses.replace(new, dwell_since_s=None)
        elif phase is Phase.DOCKING and inside:
            target = Phase.CONTACT
            reasons.append(
                f"receptacle inside the window: P_BR = {_fmt(BR)} m (window +-{_fmt(p.window_m)} m)"
            )
        elif phase is Phase.CONTACT:
            if inside:
                dwell = t if state.dwell_since_s is None else state.dwell_since_s
                new = dataclasses.replace(new, dwell_since_s=dwell)
                if t - dwell >= p.contact_confirm_s:
                    target = Phase.HOLD
                    reasons.append(f"inside the window for {t - dwell:.2f} s")
            else:
                new = dataclasses.replace(new, dwell_since_s=None)
    elif target is None and phase is Phase.BREAKAWAY:
        # the breakaway path starts from an estimate that is trusted again, never from the
        # stale or diverged one that caused it
        trusted = not any(c in _UNTRUSTED for c, _ in health)
        if state.entry_BR_p is not None and not trusted:
            # lost during the breakaway (a telemetry gap): the autopilot holds formation
            # meanwhile, so the path's clock must not run on; it restarts at the next
            # trusted estimate (from where the UAV is then, not where the path had got to)
            new = dataclasses.replace(new, entry_BR_p=None)
            why = "; ".join(w for c, w in health if c in _UNTRUSTED)
            log.append(f"breakaway path suspended ({why}); restarts at the next trusted estimate")
        elif state.entry_BR_p is None and entry_BR is not None and trusted:
            # the estimate came back: start the breakaway path from here
            new = dataclasses.replace(new, since_s=t, entry_BR_p=entry_BR)
            log.append(f"breakaway path starts at P_BR = {_fmt(entry_BR)} m")
        elif (
            p.auto_retry
            and t - state.since_s >= p.breakaway_t_s
            and state.entry_BR_p is not None
            and not health
        ):
            target = Phase.PRE_CONTACT
            reasons.append(
                f"breakaway complete after {t - state.since_s:.1f} s and estimate "
                f"healthy; retrying (attempt {state.attempts + 2})"
            )
    if target is None:
        out = PhaseOutput(phase, phase, False, (), (), False, tuple(log))
        return new, out
    new = dataclasses.replace(
        new,
        phase=target,
        since_s=t,
        entry_BR_p=None
        if target is Phase.BREAKAWAY and any(c in _UNTRUSTED for c in causes)
        else entry_BR,
        dwell_since_s=t if target is Phase.CONTACT and inside else None,
        outside_since_s=None,
        causes=tuple(causes) if target is Phase.BREAKAWAY else state.causes,
        attempts=state.attempts + int(phase is Phase.BREAKAWAY and target is Phase.PRE_CONTACT),
    )
    what = "; ".join(reasons)
    action = {
        Phase.LINK_WAIT: "no setpoints until the link and estimate are healthy",
        Phase.PRE_CONTACT: f"flying to pre-contact P_BR = {_fmt(p.precontact_br_m)} m",
        Phase.DOCKING: f"docking path to the window in {p.t_f_s:g} s",
        Phase.CONTACT: "holding P_BR = 0",
        Phase.HOLD: "holding P_BR = 0",
        Phase.BREAKAWAY: f"breaking away to P_BR = {_fmt(p.breakaway_br_m)} m",
    }[target]
    cause_text = f" [{', '.join(c.value for c in causes)}]" if causes else ""
    log.append(f"phase {phase.value} -> {target.value}{cause_text}: {what}; {action}")
    out = PhaseOutput(
        phase=target,
        previous=phase,
        changed=True,
        reasons=tuple(reasons),
        causes=tuple(causes),
        reset_integral=target in (Phase.PRE_CONTACT, Phase.BREAKAWAY),
        log=tuple(log),
    )
    return new, out


def phase_reference(
    state: PhaseState, time_s: float, params: PhaseParams, hold_s: float = 0.0
) -> Reference | None:
    """The desired ``P_BR`` of the current phase at autopilot time ``time_s``.

    ``None`` means no setpoint (link wait; breakaway before any ``P_BR`` was known).
    ``hold_s`` is the setpoint period (see :func:`companion.guidance.path_reference`).
    """
    ph, t = state.phase, time_s - state.since_s
    start = state.entry_BR_p
    zero = np.zeros(3)
    if ph in (Phase.CONTACT, Phase.HOLD):
        return Reference(zero, zero.copy(), zero.copy())
    if ph is Phase.LINK_WAIT or start is None:
        return None
    goal, duration = {
        Phase.PRE_CONTACT: (params.precontact_br_m, params.precontact_t_s),
        Phase.DOCKING: (zero, params.t_f_s),
        Phase.BREAKAWAY: (params.breakaway_br_m, params.breakaway_t_s),
    }[ph]
    return path_reference(t, start, goal, duration, hold_s=hold_s)


class PhaseMachine:
    """Stateful wrapper of :func:`step_phase`."""

    def __init__(self, params: PhaseParams) -> None:
        self.params = params
        self.state = PhaseState()

    @classmethod
    def from_config(cls, cfg: GuidanceSection) -> PhaseMachine:
        """A machine with the ``[guidance]`` parameters."""
        return cls(PhaseParams.from_config(cfg))

    @property
    def phase(self) -> Phase:
        """The current phase."""
        return self.state.phase

    def step(self, inp: PhaseInputs) -> PhaseOutput:
        """Advance one step; see :func:`step_phase`."""
        self.state, out = step_phase(self.state, inp, self.params)
        return out

    def reference(self, time_s: float, hold_s: float = 0.0) -> Reference | None:
        """See :func:`phase_reference`."""
        return phase_reference(self.state, time_s, self.params, hold_s)


def window_contains(BR_p: ArrayLike, window_m: ArrayLike) -> bool:
    """True when the receptacle is inside the refueling window (``|P_BR_i| <= w_i``)."""
    b = np.asarray(BR_p, dtype=np.float64)
    return bool(np.all(np.isfinite(b)) and np.all(np.abs(b) <= np.asarray(window_m)))
