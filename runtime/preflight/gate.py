"""The preflight before ``usv-runtime`` takes the helm: the same checks as ``usv-preflight``, run
before the runtime opens its own link (MAVSDK then lets go of the connection). Warnings (and
unknowns, as warnings) are printed; a failed check refuses the start, naming it, unless the run
was told ``--fly-despite-failed-preflight``. No vehicle answering on the link (or a refused TCP
connection) refuses the start in any case, at the end of ``--connect-timeout``: there is no boat
to fly. A fix that is ``usv-preflight --fix``'s is named with that command."""

from __future__ import annotations

import dataclasses
import json
import time

from runtime.clock import utc_text
from runtime.link import LinkConfig
from runtime.policy import default_models_dir
from runtime.preflight.facts import CAUTIONS, FAIL, UNKNOWN, Expectations
from runtime.preflight.mavsdk_client import mavsdk_url
from runtime.preflight.onboard import policy_facts
from runtime.preflight.report import summary
from runtime.preflight.run import Waits, preflight
from runtime.settings import EXIT_VEHICLE


def expectations(settings, signed: bool = False) -> Expectations:
    """What this run relies on, from its :class:`runtime.settings.RunSettings`."""
    profile = settings.vehicle
    source = ("profile" if profile is not None and profile.cruise_throttle == settings.cruise_throttle else
              "default" if settings.cruise_throttle == LinkConfig.cruise_throttle else "--cruise-throttle")
    skipped = None
    if signed:
        skipped = "the link is signed (--signing-key) and MAVSDK's client cannot sign; run usv-preflight on the " \
                  "vehicle before turning signing on"
    return Expectations(source_system=settings.source_system, target_system=settings.target_system,
                        steering_channel=settings.steering_channel, throttle_channel=settings.throttle_channel,
                        pwm=settings.pwm, cruise_throttle=settings.cruise_throttle, cruise_throttle_source=source,
                        profile=settings.vehicle, override_timeout_s=settings.override_timeout_s,
                        vehicle_checks_skipped=skipped)


def runtime_fix(fix: str, link: str) -> str:
    """A check's fix as ``usv-runtime`` says it: the ``--fix`` of a parameter is
    ``usv-preflight``'s flag, so it is named with that command and this run's link."""
    return fix.replace("(--fix)", f"(usv-preflight --link {link} --fix)")


def preflight_gate(settings, policies, radar, signed: bool = False, log_file=None, out=print) -> int | None:
    """Run the checks; None to go on, :data:`runtime.settings.EXIT_VEHICLE` when a check failed and
    the run was not told to fly anyway. ``radar``: the run's
    :class:`runtime.radar_input.RadarSubscriber`; ``signed``: the link is signed."""
    e = expectations(settings, signed)
    url = None if e.vehicle_checks_skipped else mavsdk_url(settings.link)
    waits = Waits(connect_s=settings.connect_timeout_s, ready_s=settings.position_timeout_s,
                  radar_s=settings.radar_timeout_s, radar_window_s=1.0)
    t0 = time.monotonic()
    pre = preflight(url, e, radar, policy_facts(policies, settings.models_dir or default_models_dir()), waits)
    wall_s = time.monotonic() - t0
    failed = [c for c in pre.checks if c.level == FAIL]
    for c in pre.checks:
        if c.level in (*CAUTIONS, FAIL):
            said = {UNKNOWN: "warning (unknown)", FAIL: "FAILED"}.get(c.level, "warning")
            out(f"preflight {said}: {c.id}: {c.reason}"
                + (f" (fix: {runtime_fix(c.fix, settings.link)})" if c.fix else ""))
    out(f"preflight: {summary(pre.checks, not failed)} ({wall_s:.1f} s)")
    if log_file is not None:
        log_file.write(json.dumps({"t": None, "utc": utc_text(), "preflight": {"checks": [dataclasses.asdict(c) for c in pre.checks],
                                                            "wall_s": wall_s}}) + "\n")
        log_file.flush()
    if not failed:
        return None
    if pre.vehicle is not None and not pre.vehicle.found:   # nothing to fly, even when told to fly anyway
        out(f"preflight failed (vehicle.found): refusing to start: no vehicle on --link {settings.link}")
        return EXIT_VEHICLE
    names = ", ".join(c.id for c in failed)
    if settings.fly_despite_failed_preflight:
        out(f"preflight failed ({names}): flying anyway (--fly-despite-failed-preflight)")
        return None
    out(f"preflight failed ({names}): refusing to start; fix it, or run with --fly-despite-failed-preflight "
        "to fly a boat that is not ready")
    return EXIT_VEHICLE
