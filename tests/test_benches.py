"""The benchmarks in bench/ still run against the current code (tiny sizes; no figure is
asserted, the machines are shared). A bench that crashes is caught here, not by its next user."""

import csv
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_bench(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "bench" / f"bench_{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_runtime_tick_runs_the_avoidance_policy_on_the_shipped_model():
    bench = load_bench("runtime")
    from runtime.policy import default_models_dir, load_policies

    times = bench.tick_latency(load_policies(default_models_dir())["avoid"], 5)
    assert len(times) == 5 and all(t > 0 for t in times)


@pytest.mark.parametrize("name, argv", [("world", ["--vessels", "4", "--repeats", "1"]),
                                         ("training", ["--envs", "4", "--steps", "400", "--repeats", "1",
                                                       "--metrics", "/nonexistent.csv"]),
                                         ("inference", ["--calls", "5", "--calls-256", "2"]),
                                         ("keepout", ["--from", "30", "--to", "31", "--encounters", "head_on",
                                                      "--radar-faults", "dropout=0.2,seed={seed}"]),
                                         ("log_sync", ["--writes", "5"])])
def test_bench_main_runs(name, argv, capsys):
    assert load_bench(name).main(argv) == 0
    assert "x" in capsys.readouterr().out


def test_time_to_target_by_hand(tmp_path):
    bench = load_bench("training")
    path = tmp_path / "metrics.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["update", "global_step", "steps_per_s", "success_rate"])
        w.writerows([[1, 1000, 100, 0.5], [2, 3000, 200, 0.97], [3, 4000, 50, 0.99], [4, 5000, 50, 1.0]])
    # 1000/100 + 2000/200 + 1000/50 = 40 s to the first row at ≥ 98 %
    assert bench.time_to_target(path, 0.98) == (4000, 40.0)
    assert bench.time_to_target(path, 1.01) is None


def _ardurover_bench():
    spec = importlib.util.spec_from_file_location("_ardurover_bench", ROOT / "bench" / "_ardurover_bench.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_first_lap_floor_is_what_a_radial_entry_with_an_instant_turn_would_score():
    """A path no boat can fly: straight at the centre at 2 m/s from 3 m outside a 5 m orbit,
    then exactly on the orbit. Its first-lap RMS, worked out by hand, equals the floor, and a
    tangent entry (which a boat can fly) scores above it."""
    import math

    import numpy as np
    B = _ardurover_bench()
    radius, speed, dt = 5.0, 2.0, 0.01
    radial = [(k * dt, 0.0, -(radius + 3.0) + speed * k * dt) for k in range(int(3.0 / speed / dt) + 1)]
    t0 = radial[-1][0]
    n_lap = int(2 * math.pi * radius / speed / dt) + 2
    circle = [(t0 + k * dt, radius * math.sin(k * dt * speed / radius), -radius * math.cos(k * dt * speed / radius))
              for k in range(1, n_lap)]
    track = np.array(radial + circle)
    fig = B.orbit_figures(track, (0.0, 0.0), radius, +1)
    lap_s = fig["lap1_end_t"] - fig["band_entry_t"]
    # by hand: |d − R| = 1.5 − 2t for 0.75 s after band entry, then 0: RMS² = 1.5³ / (3·2) / lap_s
    by_hand = math.sqrt(1.5 ** 3 / (3 * speed) / lap_s)
    assert fig["whole_lap_rms_m"] == pytest.approx(by_hand, rel=0.02)
    assert fig["whole_lap_floor_m"] == pytest.approx(by_hand, rel=0.02)
    assert 0.17 < by_hand < 0.20                     # R = 5 m at 2 m/s
    # a straight tangent line onto the same orbit: above the floor
    s = np.arange(-8.0, 0.0, speed * dt)
    tangent = [((x + 8.0) / speed, x, -radius) for x in s]
    tangent += [(8.0 / speed + k * dt, radius * math.sin(k * dt * speed / radius),
                 -radius * math.cos(k * dt * speed / radius)) for k in range(1, n_lap)]
    fig_t = B.orbit_figures(np.array(tangent), (0.0, 0.0), radius, +1)
    assert fig_t["whole_lap_rms_m"] > 1.1 * fig_t["whole_lap_floor_m"]


def test_the_encounter_and_tracking_benches_run_on_one_library_case(capsys):
    assert load_bench("encounters").main(["--cases", "head_on_give_way", "--triggers", "range,tracks"]) == 0
    out = capsys.readouterr().out
    assert "| head_on_give_way | range |" in out and "| head_on_give_way | tracks |" in out
    assert load_bench("tracking").main(["--cases", "head_on_give_way", "--radar-faults", ""]) == 0
    assert "| clean radar |" in capsys.readouterr().out


def test_sitl_encounters_reads_a_runs_log_and_world_record_as_the_judge_expects():
    """bench_sitl_encounters turns the runtime's log and the world's record into the closed
    loop's Flight: a hand-made run of a head-on vessel avoided to starboard, 5 m off."""
    import math

    from sitl.encounter_evaluation import judge
    from sitl.scenario_library import Case

    bench = load_bench("sitl_encounters")
    records, psi, x, y = [], math.pi / 2, 0.0, 0.0
    for k in range(101):   # north at 2 m/s, a starboard turn from t = 2 s
        t = 0.2 * k
        records.append({"t": t, "x": x, "y": y, "heading": psi, "module": "avoid" if t >= 2.0 else "goal"})
        psi -= 0.3 * 0.2 if t >= 2.0 else 0.0
        x, y = x + 0.4 * math.cos(psi), y + 0.4 * math.sin(psi)
    records.insert(11, {"t": 2.0, "event": "goal -> avoid: approaching obstacle at 9.0 m"})
    records.append({"t": 20.0, "event": "home reached"})
    world = {"obstacles": [{"id": "O1", "track": [[0.2 * k, 0.0, 40.0 - 0.2 * k] for k in range(101)],
                            "closest_approach": {"surface_m": 5.0}}],
             "buoys": [{"id": "B1", "closest_approach": {"surface_m": 12.0}}]}
    flight = bench.as_flight(0, records, world)
    assert flight.completed and flight.mission_time_s == pytest.approx(20.0)
    assert flight.closest_by_vessel_m == {"O1": 5.0} and flight.closest_buoy_m == {"B1": 12.0}
    row = judge(flight, Case("hand", "by hand", "one_buoy", ({"id": "O1", "encounter": "head_on"},)))
    assert row["avoidance_starts"] == 1 and row["unnecessary"] == 0 and not row["collision"]
    assert row["vessels"]["O1"]["compliant"]
    assert not bench.as_flight(3, records, world).completed   # a non-zero exit is not a completed mission
