"""The readable tables ``usv-eval`` prints: navigation rows (PPO and LOS) and avoidance rows."""

from __future__ import annotations

import math


def fmt(x, spec=".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def format_table(records: list[dict]) -> str:
    avoid = [r for r in records if r["module"] == "avoid"]
    records = [r for r in records if r["module"] != "avoid"]
    if avoid:
        return (format_table(records) + "\n\n" if records else "") + format_avoid(avoid)
    head = (f"{'module':<7}{'set':<20}{'ctrl':<5}{'n':>5}{'succ':>7}{'coll':>7}{'trunc':>7}{'t_med':>7}"
            f"{'t_p95':>7}{'xt_rms':>8}{'xt_max':>8}{'yaw_osc':>8}{'min_d':>7}")
    lines = [head, "-" * len(head)]
    for r in records:
        m = r["metrics"]
        if r["kind"] == "random":
            n, succ, coll, trunc = m["episodes"], m["success_rate"], m["collision_rate"], m["truncation_rate"]
            t_med, t_p95 = m["time_s"].get("median"), m["time_s"].get("p95")
            xt = m.get("cross_track_rms_m", {}).get("median")
            xm = m.get("cross_track_max_m", {}).get("p95")
            yo = m.get("yaw_osc_rps", {}).get("median")
            md = m["min_dist_m"].get("p5")
        else:
            n, succ, coll, trunc = 1, float(m["success"]), float(m["collision"]), float(m["truncated"])
            t_med, t_p95 = m["time_s"], None
            xt, xm, yo, md = m.get("cross_track_rms_m"), m.get("cross_track_max_m"), m.get("yaw_osc_rps"), m["min_dist_m"]
        lines.append(f"{r['module']:<7}{r['scenario'][:19]:<20}{r['controller']:<5}{n:>5}{fmt(succ, '.3f'):>7}"
                     f"{fmt(coll, '.3f'):>7}{fmt(trunc, '.3f'):>7}{fmt(t_med, '.1f'):>7}{fmt(t_p95, '.1f'):>7}"
                     f"{fmt(xt, '.3f'):>8}{fmt(xm, '.3f'):>8}{fmt(yo, '.3f'):>8}{fmt(md, '.2f'):>7}")
    lines.append("random rows: rates over the batch; t_med/t_p95 of successes (s); xt_rms = median per-episode steady "
                 "cross-track RMS (m); xt_max = p95 of per-episode max |d_e| (m); yaw_osc = median (rad/s); "
                 "min_d = p5 of closest approach (m). Scenario rows: the single episode.")
    return "\n".join(lines)


def format_avoid(records: list[dict]) -> str:
    lines = [f"{'avoid':<7}{'set':<16}{'n':>6}{'coll':>7}{'clear':>7}{'trunc':>7}{'colregs':>9}{'stbd':>7}{'min_clr':>9}"]
    for r in records:
        m = r["metrics"]
        if r["kind"] == "random":
            label = "random" if r["controller"] == "ppo" else f"random {r['controller']}"
            lines.append(f"{'':<7}{label:<16}{m['episodes']:>6}{m['collision_rate']:>7.3f}{m['success_rate']:>7.3f}"
                         f"{m['truncation_rate']:>7.3f}{'':>9}{'':>7}{m['min_clearance_m']['p5']:>9.2f}")
            for enc, pe in m["per_encounter"].items():
                lines.append(f"{'':<7}{'  ' + enc:<16}{pe['episodes']:>6}{pe['collision_rate']:>7.3f}"
                             f"{pe['success_rate']:>7.3f}{'':>7}{pe['colregs_compliance']:>9.3f}"
                             f"{pe['starboard_manoeuvre_rate']:>7.3f}")
            if "collision_by_time_to_contact" in m:
                cells = [(f"{b['from_s']:g}-{b['to_s']:g} s" if math.isfinite(b["to_s"]) else
                          f">={b['from_s']:g} s or clear") + f" {b['collisions']}/{b['episodes']}"
                         for b in m["collision_by_time_to_contact"]]
                lines.append(f"{'':<7}{'  collisions by time to contact: ' + ', '.join(cells)}")
        else:
            lines.append(f"{'':<7}{r['scenario']:<16}{1:>6}{float(m['collision']):>7.3f}{float(m['success']):>7.3f}"
                         f"{float(m['truncated']):>7.3f}{float(m['colregs_compliant']):>9.3f}"
                         f"{float(m['starboard_manoeuvre']):>7.3f}{m['min_clearance_m']:>9.2f}")
    lines.append("coll/clear/trunc: outcome rates; colregs: compliance with the encounter's duty; stbd: starboard "
                 "manoeuvre rate; min_clr: closest approach, obstacle surface to own-ship centre (p5 for random, m)")
    return "\n".join(lines)
