"""What the companion computer itself sees, as preflight facts: radar scans on Zenoh and the policy files."""

from __future__ import annotations

import time

from runtime.policy import PolicyFileError, control_period_s, load_policies
from runtime.preflight.facts import PolicyFacts, RadarFacts

_KEPT_DROPPED = ("malformed", "duplicates", "out_of_order")


def _kept(stats: dict) -> int:
    return stats["received"] - sum(stats[k] for k in _KEPT_DROPPED)


def sample_radar(subscriber, first_scan_timeout_s: float, window_s: float = 2.0, clock=time.monotonic,
                 sleep=time.sleep) -> RadarFacts:
    """Scans on a :class:`runtime.radar_input.RadarSubscriber`: waits up to ``first_scan_timeout_s``
    for the first, then counts for ``window_s``. The rate is taken from the scans' stamps (the
    radar's own clock: a simulator's vehicle clock, a driver's Unix time); by arrival when the
    stamps cannot tell (one scan, or a clock restart in the window)."""
    t0 = clock()
    while subscriber.latest() is None and clock() - t0 < first_scan_timeout_s:
        sleep(0.01)
    waited = clock() - t0
    start = subscriber.stats()
    if start["stamp_s"] is None:
        return RadarFacts(subscriber.key, received=start["received"], malformed=start["malformed"],
                          last_error=start["last_error"], waited_s=waited)
    beams = {subscriber.latest()[0].n_beams}
    t_start = clock()
    while clock() - t_start < window_s:
        sleep(0.02)
        beams.add(subscriber.latest()[0].n_beams)
    end, wall = subscriber.stats(), clock() - t_start
    after_first = _kept(end) - _kept(start)
    span = end["stamp_s"] - start["stamp_s"]
    if after_first == 0:
        rate = None
    elif span > 0 and end["clock_resets"] == start["clock_resets"]:
        rate = after_first / span
    else:
        rate = after_first / wall
    return RadarFacts(subscriber.key, scans=after_first + 1, received=end["received"] - start["received"] + 1,
                      malformed=end["malformed"] - start["malformed"], last_error=end["last_error"],
                      beam_counts=tuple(sorted(beams)), rate_hz=rate, window_s=wall, waited_s=waited)


def policy_facts(policies: dict, models_dir) -> PolicyFacts:
    """The facts of policies already loaded (and so checked) by :func:`runtime.policy.load_policies`."""
    avoid = policies.get("avoid")
    return PolicyFacts(str(models_dir), modules=tuple(policies), control_period_s=control_period_s(policies),
                       radar_beams=getattr(avoid, "n_beams", None))


def load_policy_facts(models_dir) -> PolicyFacts:
    """Load and check the policy files of ``models_dir``: their facts, or the loader's refusal."""
    try:
        return policy_facts(load_policies(models_dir), models_dir)
    except PolicyFileError as e:
        return PolicyFacts(str(models_dir), error=str(e))
