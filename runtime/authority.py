"""Who is in charge of the boat: the runtime, or someone it yields to.

A boat under the runtime always has others in charge too: an operator at a ground station,
a safety pilot on the transmitter, the autopilot's own failsafes and fence. The runtime holds
authority only while the vehicle is in the mode the runtime asked for (MANUAL), armed, and
its RC overrides take effect. Anything else means someone or something took over, and the
runtime yields: it stops overriding (releases both channels), says who took over, keeps
logging and publishing status, and never switches the vehicle back by itself.

=====================================  ==================================================
seen on the vehicle (link up)          the runtime
=====================================  ==================================================
a mode it did not ask for              yields: another ground station, the RC mode switch,
                                       the fence, battery, EKF or GCS failsafe
disarmed                               yields (an operator or a failsafe disarmed it)
RC_CHANNELS no longer echo its         yields: the safety pilot's RC override enable
overrides for ``ignored_after_s``      switch (RCx_OPTION 46), or the autopilot refusing
                                       overrides
=====================================  ==================================================

Hand-back is an explicit act, never a side effect (:meth:`Authority.resume`): the operator's
``resume`` command on the runtime's command key, or the safety pilot's override-enable switch
moved back to high. An operator who selects MANUAL to drive by hand is not handing back: the
runtime goes on waiting, and its overrides never take the sticks away.

The one exception (:func:`after_link_loss`): a HOLD the vehicle entered through its own GCS
failsafe while the runtime's link was lost — the runtime saw the loss and the autopilot says
"GCS Failsafe" (or "Radio Failsafe": :data:`FAILSAFE_TEXTS`) — is the runtime's own absence,
not a takeover: once the link is back the mission resumes where it was
(``resume_after_failsafe`` False: it waits for a hand-back).

Pure: no sockets, clocks or files; the shell (:mod:`runtime.runner`) feeds it what the
vehicle reports and acts on its answers.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass

from runtime.link import ARDUROVER_MODES, MODE_NAMES

MANUAL, HOLD = ARDUROVER_MODES["MANUAL"], ARDUROVER_MODES["HOLD"]
OVERRIDE_ENABLE_AUX_FUNCTION = 46
"""ArduPilot's RC aux function RC_OVERRIDE_ENABLE (``RCx_OPTION 46``): switch low, GCS RC
overrides are ignored; high, they are taken (libraries/RC_Channel/RC_Channel.cpp)."""
AUX_SWITCH_HIGH_PWM = 1800
"""An aux switch reads high above this (ArduPilot's ``AUX_SWITCH_PWM_TRIGGER_HIGH``)."""
OVERRIDE_ECHO_TOLERANCE_US = 5
"""An RC_CHANNELS value within this of a PWM the runtime sent echoes it (ArduPilot reports the
override value itself)."""
TEXT_MEMORY_S = 3.0
"""STATUSTEXTs this recent (mission seconds) are quoted as the cause of a takeover."""
FAILSAFE_TEXTS = ("GCS Failsafe", "Radio Failsafe")
"""ArduRover's STATUSTEXTs of its GCS failsafe (Rover/failsafe.cpp, ``failsafe_trigger``): "%s
Failsafe" when it triggers and "%s Failsafe Cleared" when it ends, where %s names the check that
ran the trigger — "GCS" from ``gcs_failsafe_check``, but "Radio" when ``radio_failsafe_check``,
which calls it on every RC read with the GCS bit already set, comes first."""


class Cause(enum.Enum):
    MODE = "mode changed"
    DISARMED = "disarmed"
    OVERRIDES_IGNORED = "overrides ignored"
    OPERATOR = "operator's pause"
    LINK_LOSS = "changed during a link loss"
    POSITION = "position jump"


def mode_name(mode: int | None) -> str:
    return "unknown" if mode is None else MODE_NAMES.get(mode, f"mode {mode}")


def attribute(texts) -> str | None:
    """The autopilot's own words for a takeover, out of its recent STATUSTEXTs: the newest one
    that names a failsafe, the fence, the battery, the EKF, a mode or a disarm; None when none
    does (an unrelated text is not quoted as a cause)."""
    keys = ("failsafe", "fence", "battery", "batt", "ekf", "mode", "disarm", "crash", "radio", "glitch")
    named = [t for t in texts if t and not t.startswith("[runtime]") and any(k in t.lower() for k in keys)]
    return named[-1] if named else None


@dataclass(frozen=True)
class Yield:
    """Why the runtime stopped steering: its cause, who or what took over, and when."""

    cause: Cause
    t_s: float
    mode: int | None
    text: str | None
    """The autopilot's STATUSTEXT that explains it, or None."""

    def describe(self) -> str:
        said = f"; autopilot says {self.text!r}" if self.text else ""
        if self.cause is Cause.MODE:
            return f"the vehicle switched to {mode_name(self.mode)} (not asked for by the runtime){said}"
        if self.cause is Cause.DISARMED:
            return f"the vehicle was disarmed{said}"
        if self.cause is Cause.OVERRIDES_IGNORED:
            return ("the vehicle no longer follows the runtime's RC overrides (the safety pilot's override "
                    f"switch, RCx_OPTION 46?){said}")
        if self.cause is Cause.POSITION:
            return ("the runtime asked for HOLD: the vehicle's position jumped where the boat could not have gone, "
                    f"and stays there{said}; check the GNSS and 'resume' to trust the position it reports now")
        if self.cause is Cause.LINK_LOSS:
            return f"the vehicle was put in {mode_name(self.mode)} while the link was lost{said}"
        return "paused by the operator's command"


class OverrideEcho:
    """Do the runtime's RC overrides take effect? ArduPilot reports an active override as the
    channel's value in RC_CHANNELS; when the safety pilot's switch (or anything else) makes the
    vehicle ignore them, RC_CHANNELS shows the transmitter's sticks instead. Ignored: for
    ``ignored_after_s`` (at least ``min_samples`` RC_CHANNELS messages) no value of the steering
    or the throttle channel matched a PWM sent on it in the ``latency_s`` before."""

    def __init__(self, ignored_after_s: float = 1.0, latency_s: float = 1.0, min_samples: int = 3):
        self.ignored_after_s, self.latency_s, self.min_samples = ignored_after_s, latency_s, min_samples
        self._sent: deque[tuple[float, int, int]] = deque()
        self._mismatch_since: float | None = None
        self._mismatches = 0

    def reset(self) -> None:
        self._sent.clear()
        self._mismatch_since, self._mismatches = None, 0

    def sent(self, t_s: float, steering_pwm: int, throttle_pwm: int) -> None:
        self._sent.append((t_s, int(steering_pwm), int(throttle_pwm)))
        while self._sent and self._sent[0][0] < t_s - 3 * self.latency_s:
            self._sent.popleft()

    def reported(self, t_s: float, steering_pwm: int, throttle_pwm: int) -> bool:
        """One RC_CHANNELS sample; returns True once the overrides count as ignored."""
        recent = [(s, th) for t, s, th in self._sent if t_s - self.latency_s <= t <= t_s + 0.05]
        if not recent:
            return False   # nothing sent lately: nothing to echo
        tol = OVERRIDE_ECHO_TOLERANCE_US
        echoed = (any(abs(steering_pwm - s) <= tol for s, _ in recent)
                  and any(abs(throttle_pwm - th) <= tol for _, th in recent))
        if echoed:
            self._mismatch_since, self._mismatches = None, 0
            return False
        if self._mismatch_since is None:
            self._mismatch_since = t_s
        self._mismatches += 1
        return self._mismatches >= self.min_samples and t_s - self._mismatch_since >= self.ignored_after_s


class Resume(enum.Enum):
    CARRY_ON = "carry on"
    """Nothing changed while the link was lost: go on steering."""
    AFTER_FAILSAFE = "resume after failsafe"
    """The vehicle's GCS failsafe held it: the runtime takes MANUAL again and goes on."""
    YIELD = "yield"
    """Someone else took over (or the failsafe exception is switched off): wait for a hand-back."""


def after_link_loss(mode: int | None, armed: bool, failsafe_said: bool, resume_after_failsafe: bool,
                    commanded: int = MANUAL) -> Resume:
    """What the runtime does once a link it saw lost is back, from the vehicle's first
    HEARTBEAT after it: still in the commanded mode and armed, carry on; in HOLD with the
    autopilot having said "GCS Failsafe", the failsafe exception; anything else, yield."""
    if mode == commanded and armed:
        return Resume.CARRY_ON
    if mode == HOLD and armed and failsafe_said:
        return Resume.AFTER_FAILSAFE if resume_after_failsafe else Resume.YIELD
    return Resume.YIELD


class Authority:
    """The runtime's authority over the vehicle, observed every time the vehicle reports."""

    def __init__(self, commanded_mode: int = MANUAL):
        self.commanded_mode = commanded_mode
        self.yielded: Yield | None = None
        self.takeovers: list[Yield] = []
        self._texts: deque[tuple[float, str]] = deque(maxlen=40)

    @property
    def held(self) -> bool:
        return self.yielded is None

    def note_texts(self, t_s: float, texts) -> None:
        for text in texts:
            self._texts.append((t_s, text))

    def recent_texts(self, t_s: float, within_s: float = TEXT_MEMORY_S) -> list[str]:
        return [x for t, x in self._texts if t_s - within_s <= t <= t_s + within_s]

    def said_since(self, t_s: float, fragments) -> bool:
        """Any STATUSTEXT noted at or after ``t_s`` contains one of ``fragments`` (any case)."""
        return any(t >= t_s and any(f.lower() in x.lower() for f in fragments) for t, x in self._texts)

    def observe(self, t_s: float, mode: int | None, armed: bool) -> Yield | None:
        """The vehicle's HEARTBEAT while the runtime holds authority; the :class:`Yield` when it
        has just been lost, else None."""
        if not self.held or mode is None:
            return None
        if mode != self.commanded_mode:
            return self.lose(Cause.MODE, t_s, mode)
        if not armed:
            return self.lose(Cause.DISARMED, t_s, mode)
        return None

    def lose(self, cause: Cause, t_s: float, mode: int | None) -> Yield:
        y = Yield(cause, t_s, mode, attribute(self.recent_texts(t_s)))
        self.yielded = y
        self.takeovers.append(y)
        return y

    def resume(self) -> Yield | None:
        """Authority back (the operator's hand-back, or the failsafe exception); returns what had
        been yielded to."""
        y, self.yielded = self.yielded, None
        return y
