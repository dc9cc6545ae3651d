"""The figures of ``usv-eval``: the navigation scenarios (the paper's Figures 17–19), the
success rate per randomised-hull bin, and the avoidance encounters (Figure 20), collisions
and collision rate by time to contact."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np

from runtime import constants as C
from sitl import vessel as V
from training.evaluate.avoid import collision_by_time_to_contact
from training.evaluate.metrics import HULL_FIELDS, episode_metrics, success_by_hull
from training.evaluate.rollouts import Rollout
from training.evaluate.scenarios import SCENARIOS, Scenario
from training.evaluate.tables import fmt

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402


HULL_LABELS = {"hull_speed_mps": "hull speed (m/s)", "yaw_time_constant_s": "Nomoto T (s)",
               "rudder_gain_per_m": "rudder gain K (1/(m·rad))", "wind_speed_mps": "wind (m/s)"}


def plot_success_by_hull(episodes: list[dict], ctx, path: Path, n_bins: int = 5, outcome: str = "success",
                         label: str = "success rate") -> str:
    """The rate of ``outcome`` (success, or for avoidance no collision) over a randomised batch per
    quintile of each randomised vessel figure: which boats (and winds) a policy is reliable on."""
    bins = success_by_hull(episodes, n_bins, outcome)
    fig, axes = plt.subplots(1, len(HULL_FIELDS), figsize=(3.4 * len(HULL_FIELDS), 3.2), sharey=True)
    for ax, key in zip(axes, HULL_FIELDS):
        for b in bins.get(key, []):
            rate = b["success_rate"]
            ax.bar((b["lo"] + b["hi"]) / 2, rate, width=(b["hi"] - b["lo"]) * 0.9,
                   color="tab:green" if rate >= 0.98 else ("tab:orange" if rate >= 0.9 else "tab:red"))
            ax.text((b["lo"] + b["hi"]) / 2, min(rate, 1.0) + 0.01, f"{rate:.0%}\nn={b['episodes']}",
                    ha="center", va="bottom", fontsize=7)
        ax.set_xlabel(HULL_LABELS[key])
        ax.set_ylim(0, 1.15)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel(label)
    fig.suptitle(f"{ctx.module}: {label} by randomised vessel ({len(episodes)} episodes, seed {ctx.seed}; "
                 f"bins of equal count)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


def _draw_scene(ax, sc: Scenario, ro: Rollout, label: str, color: str, draw_static: bool = True):
    ep = ro.episode(0)
    gx, gy = sc.goal_xy
    if draw_static:
        if sc.module == "circle":
            ax.add_patch(Circle((gx, gy), sc.orbit_radius_m, fill=False, ls="--", lw=1.2, color="tab:green",
                                label=f"desired orbit R = {sc.orbit_radius_m:g} m"))
            ax.add_patch(Circle((gx, gy), C.BUOY_RADIUS_M, color="tab:orange", label="buoy"))
        else:
            ax.add_patch(Circle((gx, gy), C.GOAL_TOLERANCE_M, color="tab:orange", alpha=0.8, label="goal area"))
        x0, y0, psi0 = sc.start_xy_psi
        ax.plot([x0], [y0], "ks", ms=6, label="start")
        ax.annotate("", xy=(x0 + 3 * math.cos(psi0), y0 + 3 * math.sin(psi0)), xytext=(x0, y0),
                    arrowprops=dict(arrowstyle="->", color="k"))
    ax.plot(ep["x"], ep["y"], "-", color=color, lw=1.6, label=label)
    ax.plot(ep["x"][-1:], ep["y"][-1:], "o", color=color, ms=5)


def _wind_arrow(ax, sc: Scenario):
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    span = max(x1 - x0, y1 - y0)
    length = 0.12 * span
    bx, by = x0 + 0.06 * (x1 - x0), y1 - 0.08 * (y1 - y0)
    dx, dy = length * math.cos(sc.wind_direction_rad), length * math.sin(sc.wind_direction_rad)
    ax.annotate("", xy=(bx + dx, by + dy), xytext=(bx, by), arrowprops=dict(arrowstyle="-|>", color="tab:blue", lw=2))
    ax.text(bx, by - 0.05 * (y1 - y0), f"wind {sc.wind_speed_mps:g} m/s", color="tab:blue", fontsize=8)


def _outcome(m: dict) -> str:
    what = "success" if m["success"] else ("collision" if m["collision"] else "truncated")
    return f"{what} in {m['time_s']:.1f} s"


def _frame(ax, ro_list, sc: Scenario, pad: float = 4.0):
    xs = np.concatenate([r.episode(0)["x"] for r in ro_list] + [[sc.goal_xy[0] - sc.orbit_radius_m,
                                                                 sc.goal_xy[0] + sc.orbit_radius_m]])
    ys = np.concatenate([r.episode(0)["y"] for r in ro_list] + [[sc.goal_xy[1] - sc.orbit_radius_m,
                                                                 sc.goal_xy[1] + sc.orbit_radius_m]])
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    half = max(xs.max() - xs.min(), ys.max() - ys.min()) / 2 + pad
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")


def plot_scenarios(ctx: EvalContext, rollouts: dict) -> list[str]:
    """Figures 17/18 (PPO per scenario) and 19 (PPO vs LOS, circle scenarios); returns the paths."""
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    scs = SCENARIOS[ctx.module]
    fig, axes = plt.subplots(1, len(scs), figsize=(5.2 * len(scs), 5.2), squeeze=False)
    for ax, sc in zip(axes[0], scs):
        ro = rollouts[(sc.name, "ppo")]
        _draw_scene(ax, sc, ro, "PPO", "tab:red")
        _frame(ax, [ro], sc)
        _wind_arrow(ax, sc)
        ax.set_title(f"{sc.name}\nPPO: {_outcome(episode_metrics(ro, 0))}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{ctx.module} navigation, validation scenarios (checkpoint step "
                 f"{ctx.checkpoint_info.get('global_step', '?')})", fontsize=10)
    fig.tight_layout()
    path = ctx.out_dir / ("fig17_goal.png" if ctx.module == "goal" else "fig18_circle.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(str(path))
    if ctx.module == "circle":
        for sc in scs:
            ppo, los = rollouts[(sc.name, "ppo")], rollouts[(sc.name, "los")]
            fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.5, 5.0), gridspec_kw={"width_ratios": [1, 1.2]})
            _draw_scene(a1, sc, ppo, "PPO", "tab:red")
            _draw_scene(a1, sc, los, "LOS", "tab:blue", draw_static=False)
            _frame(a1, [ppo, los], sc)
            _wind_arrow(a1, sc)
            a1.legend(fontsize=7, loc="lower right")
            a1.set_title(f"{sc.name}: PPO {_outcome(episode_metrics(ppo, 0))}, "
                         f"LOS {_outcome(episode_metrics(los, 0))}", fontsize=9)
            for ro, name, color in ((ppo, "PPO", "tab:red"), (los, "LOS", "tab:blue")):
                ep = ro.episode(0)
                m = episode_metrics(ro, 0)
                a2.plot(ep["t"], ep["d_e"], color=color, lw=1.3,
                        label=f"{name} (steady RMS {fmt(m['cross_track_rms_m'])} m)")
            a2.axhspan(-C.ORBIT_TOLERANCE_M, C.ORBIT_TOLERANCE_M, color="tab:green", alpha=0.12, label="±D_t")
            a2.axhline(0.0, color="k", lw=0.6)
            lo = min(-2.0, np.nanmin(np.concatenate([ppo.episode(0)["d_e"], los.episode(0)["d_e"]])))
            a2.set_ylim(max(lo, -sc.orbit_radius_m) - 0.3, 3.0)
            a2.set_xlabel("time (s)")
            a2.set_ylabel("lateral error d_e = d_g − R (m)")
            a2.grid(True, alpha=0.3)
            a2.legend(fontsize=8)
            a2.set_title("lateral error (clipped at +3 m during the approach)", fontsize=9)
            fig.tight_layout()
            path = ctx.out_dir / f"fig19_{sc.name}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            paths.append(str(path))
    return paths


def plot_encounters(records: list[dict], path: Path) -> str:
    fig, axes = plt.subplots(1, len(records), figsize=(4 * len(records), 4.6))
    for ax, rec in zip(np.atleast_1d(axes), records):
        own, obs = np.array(rec["track"]), np.array(rec["obstacle"])
        ax.plot(own[:, 0], own[:, 1], color="tab:red", lw=2, label="own ship")
        ax.plot(obs[:, 0], obs[:, 1], color="0.3", lw=1.5, ls="--", label="obstacle")
        for k in range(0, len(own), 10):  # same-time markers every 2 s
            ax.plot([own[k, 0], obs[k, 0]], [own[k, 1], obs[k, 1]], color="0.85", lw=0.6)
        ax.add_patch(plt.Circle(obs[-1], C.OBSTACLE_RADIUS_M, color="0.3", alpha=0.5))
        ax.add_patch(plt.Circle(own[-1], C.SAFETY_RADIUS_M, color="tab:red", alpha=0.25))
        outcome = "collision" if rec["collision"] else ("clear" if rec["success"] else "truncated")
        ax.set_title(f"{rec['encounter'].replace('_', '-')}: {outcome}\nclosest {rec['min_clearance_m']:.2f} m, "
                     f"starboard {rec['max_starboard_deg']:.0f}°, COLREGs {'yes' if rec['colregs_compliant'] else 'no'}",
                     fontsize=9)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x' (m, starboard +)")
    np.atleast_1d(axes)[0].set_ylabel("y' (m, along the reference heading)")
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="lower left")
    fig.suptitle("Obstacle avoidance, local frame of the locked reference (cf. paper Figure 20)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_collision_rudders(policy_eps: list[dict], scripted_eps: list[dict], path: Path, most: int = 12) -> str:
    """Rudder against time in the policy's collisions (up to ``most``), each beside the scripted
    turn on the same encounter and hull: where the two part is where the policy lost the boat."""
    hits = [i for i, e in enumerate(policy_eps) if e["collision"]][:most]
    cols = min(4, len(hits))
    rows = math.ceil(len(hits) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), sharey=True, squeeze=False)
    for ax, i in zip(axes.flat, hits):
        for eps, colour, name in ((policy_eps, "C3", "policy"), (scripted_eps, "C0", "scripted turn")):
            e = eps[i]
            t = np.arange(1, len(e["rudder"]) + 1) * V.CONTROL_PERIOD_S
            end = "collision" if e["collision"] else ("clear" if e["success"] else "truncated")
            ax.plot(t, np.degrees(e["rudder"]), color=colour, lw=1.4, label=f"{name}: {end}")
            if e["collision"]:
                ax.plot(t[-1], math.degrees(e["rudder"][-1]), "x", color=colour, ms=8)
        h = policy_eps[i].get("hull", {})
        ax.set_title(f"#{i} {policy_eps[i]['encounter'].replace('_', '-')}\n"
                     f"K {h.get('rudder_gain_per_m', float('nan')):.2f}, T {h.get('yaw_time_constant_s', float('nan')):.2f} s",
                     fontsize=8)
        ax.axhline(0.0, color="0.7", lw=0.6)
        ax.set_xlim(0, 10)
        ax.legend(fontsize=6, loc="upper right")
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(hits):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("rudder (deg, + port)")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("Avoidance collisions: the policy's rudder against a hard starboard turn on the same encounter", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_time_to_contact(batches: dict[str, list[dict]], path: Path) -> str:
    """Collision rate per bin of the time to contact at first sight, one bar per controller,
    with the number of encounters in each bin: how much of the failure is the radar horizon."""
    fig, ax = plt.subplots(figsize=(7, 3.8))
    width = 0.8 / max(1, len(batches))
    for k, (name, eps) in enumerate(batches.items()):
        bins = collision_by_time_to_contact(eps)
        x = np.arange(len(bins)) + (k - (len(batches) - 1) / 2) * width
        rates = [100 * b["collision_rate"] if b["episodes"] else 0.0 for b in bins]
        bars = ax.bar(x, rates, width, label=f"{name}: {sum(b['collisions'] for b in bins)} collisions")
        for bar, b in zip(bars, bins):
            ax.annotate(f"{b['collisions']}", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                        ha="center", va="bottom", fontsize=7)
    bins = collision_by_time_to_contact(next(iter(batches.values())))
    ax.set_xticks(np.arange(len(bins)),
                  [f"{b['from_s']:g}–{b['to_s']:g} s\n({b['episodes']} enc.)" if math.isfinite(b["to_s"])
                   else f"≥ {b['from_s']:g} s or clear\n({b['episodes']} enc.)" for b in bins], fontsize=8)
    ax.set_xlabel("time to contact at first sight, both holding their velocity (clear: they would miss)")
    ax.set_ylabel("collisions (%)")
    ax.set_title("Avoidance collisions by the time the radar horizon leaves", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
