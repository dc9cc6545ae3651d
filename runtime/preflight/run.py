"""One preflight: the facts gathered (vehicle through MAVSDK, radar at the same time), the checks
run, and ``--fix``'s writes read back. Shared by ``usv-preflight`` and ``usv-runtime``."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from runtime.preflight.checks import recommended_changes, run_checks, verdict
from runtime.preflight.facts import Check, Expectations, ParamChange, PolicyFacts, RadarFacts, VehicleFacts
from runtime.preflight.mavsdk_client import gather_vehicle, write_params
from runtime.preflight.onboard import sample_radar


@dataclass
class Waits:
    connect_s: float = 10.0
    """For the vehicle to answer."""
    ready_s: float = 30.0
    """Then for its position and pre-arm checks."""
    radar_s: float = 10.0
    """For the first radar scan."""
    radar_window_s: float = 2.0
    """Then counting scans."""


@dataclass
class Preflight:
    checks: list[Check]
    changes: list[ParamChange]
    vehicle: VehicleFacts | None
    fixed: dict | None = field(default=None)
    """``--fix``: {name: {"written", "read_back", "error"}}."""

    def ready(self, strict: bool = False) -> bool:
        ok, _ = verdict(self.checks, strict)
        return ok and not self.fix_failed()

    def fix_failed(self) -> list[str]:
        """The parameters a ``--fix`` wrote that do not read back as written."""
        return [n for n, f in (self.fixed or {}).items() if f["error"] or f["read_back"] != f["written"]]


def gather(url: str | None, subscriber, waits: Waits) -> tuple[VehicleFacts | None, RadarFacts | None]:
    """Vehicle facts (none without ``url``) while the radar is sampled on another thread. An
    exception (a signal, a link MAVSDK cannot open) ends the radar's sampling at once too, and
    so does a vehicle that did not answer: there is then no boat to get ready, and no radar facts
    are returned (the radar is not judged)."""
    stop = threading.Event()
    clock = lambda: time.monotonic() + (1e9 if stop.is_set() else 0.0)   # noqa: E731  (a stop ends its waits)
    with ThreadPoolExecutor(max_workers=1) as pool:
        radar = pool.submit(sample_radar, subscriber, waits.radar_s, waits.radar_window_s, clock,
                            stop.wait) if subscriber else None
        try:   # a signal while the radar is still sampled must end its sampling too, not wait it out
            vehicle = gather_vehicle(url, waits.connect_s, waits.ready_s) if url else None
            if vehicle is not None and not vehicle.found:
                stop.set()
                if radar:
                    radar.result()   # ended at once by the stop
                return vehicle, None
            return vehicle, radar.result() if radar else None
        except BaseException:
            stop.set()
            raise


def preflight(url: str | None, e: Expectations, subscriber, policies: PolicyFacts | None, waits: Waits) -> Preflight:
    vehicle, radar = gather(url, subscriber, waits)
    checks = run_checks(vehicle, e, radar, policies)
    return Preflight(checks, recommended_changes(vehicle, e) if vehicle else [], vehicle)


def fix(pre: Preflight, url: str, e: Expectations, policies: PolicyFacts | None, waits: Waits) -> Preflight:
    """Write ``pre.changes`` with MAVSDK's Param plugin, then read every parameter back through a
    fresh MAVSDK session and check again (the radar facts of ``pre`` kept)."""
    vehicle = pre.vehicle
    errors = write_params(url, pre.changes, vehicle.int_params, waits.connect_s)
    after = gather_vehicle(url, waits.connect_s, min(waits.ready_s, 5.0))
    fixed = {c.name: {"written": c.value, "read_back": after.params.get(c.name), "error": errors.get(c.name)}
             for c in pre.changes}
    radar = next((c for c in pre.checks if c.id == "radar"), None)
    checks = [c for c in run_checks(after, e, None, policies) if c.id != "policies"]
    checks += [c for c in (radar, next((c for c in pre.checks if c.id == "policies"), None)) if c is not None]
    return Preflight(checks, recommended_changes(after, e), after, fixed)
