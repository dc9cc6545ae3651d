"""Traffic with behaviour (sitl/traffic.py): each behaviour against hand-computed geometry, in the
model, the world simulator's core, the avoidance environment and the closed loop; the library."""

import math
import pathlib

import numpy as np
import pytest

from runtime.tracking import closest_point_of_approach
from sitl import traffic as T
from sitl.scenario import load_scenario, parse_scenario
from sitl.world_truth import OwnPose, World

ROOT = pathlib.Path(__file__).resolve().parents[1]
OWN_V = np.array([0.0, 2.0])          # the own ship runs straight north at 2 m/s from the origin
DT = 0.1


def run(behaviour, start_xy, velocity_xy, steps=600, dt=DT, own_v=OWN_V, turn_rate_rps=None):
    """Step one vessel against a straight-running own ship; per step (t, vessel xy, state before
    the step, own xy)."""
    b = T.behaviour(behaviour)
    if turn_rate_rps is not None:
        b = T.TrafficBehaviour(**{**b.__dict__, "turn_rate_rps": turn_rate_rps})
    arrays = T.BehaviourArrays.of([[b]])
    state = T.TrafficState.of(np.array([[velocity_xy]], float))
    xy, own, out = np.array([[start_xy]], float), np.zeros(2), []
    for k in range(steps):
        out.append((k * dt, xy[0, 0].copy(), state, own.copy()))
        state = T.steer(state, arrays, xy, own[None], own_v[None], dt)
        xy = xy + state.velocity_xy * dt
        own = own + own_v * dt
    return out


def collision_start(vessel_v, range_m, own_v=OWN_V):
    """Where a vessel must be, ``range_m`` from the own ship at the origin, to hit it (both straight)."""
    w = np.asarray(vessel_v, float) - own_v
    return -w / np.linalg.norm(w) * range_m


def min_distance(rows):
    return min(float(np.linalg.norm(xy - own)) for _, xy, _, own in rows)


# ------------------------------------------------------------------ geometry
def test_roles_from_the_vessels_point_of_view():
    own, north = np.zeros(2), OWN_V
    east, west, south = 0.0, math.pi, -math.pi / 2
    role = lambda xy, course, v=north: int(T.encounter_role(np.array(xy, float), course, own, v))  # noqa: E731
    assert role([0.0, 20.0], south) == T.HEAD_ON
    assert role([-20.0, 10.0], east) == T.CROSSING_GIVE_WAY       # from our port: we are on its starboard side
    assert role([20.0, 10.0], west) == T.CROSSING_STAND_ON        # from our starboard: we are on its port side
    assert role([0.0, -10.0], math.pi / 2) == T.OVERTAKING        # astern of us, on our course
    assert role([0.0, 10.0], math.pi / 2) == T.OVERTAKEN          # ahead of us, on our course
    assert role([0.0, 10.0], south, np.zeros(2)) == T.OWN_STOPPED


# ------------------------------------------------------------------ behaviours
def test_give_way_in_a_port_crossing_turns_to_starboard_by_the_set_angle_when_tcpa_crosses_its_threshold():
    """From our port at 1 m/s east, on a collision course from 60 m. At TCPA 20 s the range is
    20·|w| = 20·√5 m, p = (-20, 40); turned 40° to starboard, w = (cos 40°, -sin 40° - 2) and
    the CPA |p × w| / |w| = 8.07 m, beyond the 4 m safe distance. Past and clear, it resumes."""
    b = T.PRESETS["give_way"]
    rows = run("give_way", collision_start([1.0, 0.0], 60.0), [1.0, 0.0], turn_rate_rps=math.inf)
    tcpa = [float(closest_point_of_approach(xy - own, s.velocity_xy[0, 0] - OWN_V)[1]) for _, xy, s, own in rows]
    first = next(k for k, t in enumerate(tcpa) if t <= b.action_tcpa_s)
    assert all(np.array_equal(s.velocity_xy[0, 0], [1.0, 0.0]) for _, _, s, _ in rows[:first + 1])
    turned = rows[first + 1][2]
    assert turned.target_course_rad[0, 0] == pytest.approx(-b.turn_rad)                 # 40° to starboard
    assert turned.velocity_xy[0, 0] == pytest.approx([math.cos(b.turn_rad), -math.sin(b.turn_rad)])
    p, w = np.array([-20.0, 40.0]), np.array([math.cos(b.turn_rad), -math.sin(b.turn_rad) - 2.0])
    by_hand = abs(p[0] * w[1] - p[1] * w[0]) / np.linalg.norm(w)
    assert by_hand == pytest.approx(8.07, abs=0.01) and by_hand > b.safe_cpa_m
    _, xy, _, own = rows[first + 1]
    cpa_then = float(closest_point_of_approach(xy - own, turned.velocity_xy[0, 0] - OWN_V)[0])
    assert cpa_then == pytest.approx(by_hand, abs=0.1)           # TCPA crossed 20 s within one step
    # it resumes its course once that course passes safe_cpa_m + clear_margin_m clear: the pass
    assert min_distance(rows) == pytest.approx(b.safe_cpa_m + b.clear_margin_m, abs=0.1)
    resumed = [k for k, (_, _, s, _) in enumerate(rows) if k > first + 1 and not s.manoeuvring[0, 0]]
    assert resumed and rows[-1][2].course_rad[0, 0] == pytest.approx(0.0)        # back on course east


def test_give_way_swings_at_its_turn_rate():
    b = T.PRESETS["give_way"]
    rows = run("give_way", collision_start([1.0, 0.0], 60.0), [1.0, 0.0])
    k = next(i for i, (_, _, s, _) in enumerate(rows) if s.manoeuvring[0, 0])
    swings = [rows[k + j][2].course_rad[0, 0] for j in range(3)]
    assert swings == pytest.approx([-b.turn_rate_rps * DT * (j + 1) for j in range(3)])


@pytest.mark.parametrize("name", ["hold", "ignore"])
def test_hold_and_ignore_keep_course_and_speed_into_a_collision(name):
    rows = run(name, collision_start([1.0, 0.0], 60.0), [1.0, 0.0])
    assert all(np.array_equal(s.velocity_xy[0, 0], [1.0, 0.0]) for _, _, s, _ in rows)
    assert min_distance(rows) < 0.2


def test_hold_reproduces_constant_velocity_bit_for_bit():
    """The scripted obstacle as before: x += v·dt with v = s·(cos χ, sin χ) untouched."""
    course, speed = 2.1, 1.3
    v = np.array([speed * math.cos(course), speed * math.sin(course)])
    rows = run("hold", [5.0, 12.0], v, steps=300)
    xy = np.array([5.0, 12.0])
    for _, got, state, _ in rows:
        assert np.array_equal(got, xy) and np.array_equal(state.velocity_xy[0, 0], v)
        xy = xy + v * DT


def test_head_on_gives_way_to_starboard_and_passes_port_to_port():
    """Dead ahead, coming south: both see a head-on encounter; the vessel turns to *its*
    starboard (west, a clockwise course change) as the own ship would to its own (east)."""
    start = np.array([0.0, 40.0])
    assert int(T.encounter_role(start, -math.pi / 2, np.zeros(2), OWN_V)) == T.HEAD_ON
    assert int(T.encounter_role(np.zeros(2), math.pi / 2, start, [0.0, -1.0])) == T.HEAD_ON
    rows = run("give_way", start, [0.0, -1.0], steps=300)
    k = next(i for i, (_, _, s, _) in enumerate(rows) if s.manoeuvring[0, 0])
    s = rows[k][2]
    turn = float(s.nominal_course_rad[0, 0] - s.target_course_rad[0, 0])
    assert turn >= T.PRESETS["give_way"].turn_rad                         # clockwise: to starboard
    passing = [xy for _, xy, _, own in rows if abs(xy[1] - own[1]) < 0.5]
    assert passing and passing[0][0] < -T.PRESETS["give_way"].safe_cpa_m + 0.5   # west of us: port to port
    assert min_distance(rows) >= T.PRESETS["give_way"].safe_cpa_m


def test_an_overtaker_gives_way_and_an_overtaken_vessel_stands_on_even_when_drawn_abeam():
    b = T.PRESETS["give_way"]
    rows = run("give_way", [0.0, -20.0], [0.0, 3.0], steps=400)                 # overtaking us at 3 m/s
    assert any(s.manoeuvring[0, 0] for _, _, s, _ in rows)
    assert min_distance(rows) >= b.safe_cpa_m
    # we overtake it 2 m to its starboard: in the end we are abeam on its starboard side, which
    # a fresh look would call a crossing it must give way in; rule 13(d) keeps it the stand-on vessel
    rows = run("give_way", [-2.0, 15.0], [0.0, 0.5], steps=400)
    assert all(np.array_equal(s.velocity_xy[0, 0], [0.0, 0.5]) for _, _, s, _ in rows)
    assert int(rows[-1][2].role[0, 0]) in (T.OVERTAKEN, T.NO_ROLE)


def test_a_stand_on_vessel_in_a_starboard_crossing_holds():
    rows = run("give_way", collision_start([-1.0, 0.0], 60.0), [-1.0, 0.0])
    assert all(np.array_equal(s.velocity_xy[0, 0], [-1.0, 0.0]) for _, _, s, _ in rows)


def test_late_gives_way_only_at_its_short_tcpa():
    late = T.PRESETS["late"]
    rows = run("late", collision_start([1.0, 0.0], 60.0), [1.0, 0.0], turn_rate_rps=math.inf)
    k = next(i for i, (_, _, s, _) in enumerate(rows) if s.manoeuvring[0, 0])
    _, xy, before, own = rows[k - 1]
    tcpa = float(closest_point_of_approach(xy - own, before.velocity_xy[0, 0] - OWN_V)[1])
    assert late.action_tcpa_s - 2 * DT < tcpa <= late.action_tcpa_s + DT
    assert min_distance(rows) < T.PRESETS["give_way"].safe_cpa_m      # too late to open the CPA fully
    assert min_distance(rows) > min_distance(run("ignore", collision_start([1.0, 0.0], 60.0), [1.0, 0.0]))


def test_no_turn_opens_the_cpa_then_the_largest_turn_and_slowing():
    """Met at 5 m from port, nothing opens 4 m: the candidate with the largest CPA."""
    b = T.PRESETS["give_way"]
    rows = run("give_way", collision_start([1.0, 0.0], 5.0), [1.0, 0.0], steps=2, turn_rate_rps=math.inf)
    s = rows[1][2]
    assert s.target_course_rad[0, 0] <= -b.turn_rad
    assert s.target_speed_mps[0, 0] in (pytest.approx(1.0), pytest.approx(b.slow_speed_fraction))


def test_unknown_behaviour_is_refused():
    with pytest.raises(ValueError, match="give_way"):
        T.behaviour("giveway")


# ------------------------------------------------------------------ the world simulator's core
def port_crossing_world(behaviour):
    start = collision_start([1.0, 0.0], 60.0)
    return World(parse_scenario({"obstacles": [
        {"id": "A", "start": {"x": float(start[0]), "y": float(start[1])}, "course_deg": 90.0, "speed_mps": 1.0,
         "behaviour": behaviour}]}).resolve())


def fly_world(world, seconds=40.0, dt=DT):
    for k in range(int(seconds / dt)):
        world.advance(k * dt, OwnPose(0.0, 2.0 * k * dt, math.pi / 2, 0.0, 2.0))
    return world


def test_the_world_moves_a_give_way_vessel_by_the_model_and_says_so():
    w = fly_world(port_crossing_world("give_way"))
    kinds = [e.kind for e in w.events]
    assert kinds[:2] == ["give_way", "resume"] and "closest_approach" in kinds
    assert w.obstacle("A").closest.best["centre_m"] > T.PRESETS["give_way"].safe_cpa_m
    assert w.record()["obstacles"][0]["behaviour"] == "give_way"


def test_the_world_keeps_a_hold_vessel_on_its_closed_form_track():
    w = fly_world(port_crossing_world("hold"))
    o = w.obstacle("A")
    for t, x, y in o.track:
        assert (x, y) == tuple(o.xy0 + o.v * (t - o.t0))
    assert o.t0 == 0.0 and w.obstacle("A").closest.best["centre_m"] < 0.1
    assert not [e for e in w.events if e.kind in ("give_way", "resume")]


# ------------------------------------------------------------------ the avoidance environment
def test_the_avoidance_env_draws_a_behaviour_per_episode_and_moves_by_it():
    from training.avoid_env import LEFT_CROSSING, AvoidVecEnv
    env = AvoidVecEnv(64, seed=1, traffic_behaviours=("hold", "give_way"))
    env.reset()
    assert set(env.behaviour) == {T.BEHAVIOURS.index("hold"), T.BEHAVIOURS.index("give_way")}
    v0 = env.obstacle_v.copy()
    env.step(np.zeros(64))
    gave = (env.behaviour == T.BEHAVIOURS.index("give_way")) & (env.encounter == LEFT_CROSSING)
    held = env.behaviour == T.BEHAVIOURS.index("hold")
    assert gave.any() and np.array_equal(env.obstacle_v[held], v0[held])
    assert not np.allclose(env.obstacle_v[gave], v0[gave])
    with pytest.raises(ValueError):
        AvoidVecEnv(1, traffic_behaviours=("polite",))


def test_the_avoidance_env_by_default_is_the_hold_env():
    from training.avoid_env import AvoidVecEnv
    a, b = AvoidVecEnv(8, seed=4), AvoidVecEnv(8, seed=4, traffic_behaviours=("hold",))
    a.reset(), b.reset()
    xy = a.obstacle_xy.copy()
    for _ in range(30):
        u = np.linspace(-1, 1, 8)
        ra, rb = a.step(u), b.step(u)
        assert np.array_equal(a.obstacle_xy, b.obstacle_xy) and np.array_equal(ra[1], rb[1])
    assert not np.array_equal(xy, a.obstacle_xy)


def test_usv_train_passes_the_behaviours_to_the_env():
    from training.config import PPOConfig
    from training.ppo import make_env
    env = make_env(PPOConfig.for_task("avoid", n_envs=2, image_size_px=16, traffic_behaviours=("late", "ignore")))
    assert env.traffic_behaviours == ("late", "ignore")


# ------------------------------------------------------------------ the library
def test_every_library_case_is_a_valid_scenario_with_its_plan():
    from sitl import scenario_library as L
    names = L.case_names()
    assert len(names) == len(set(names)) >= 16 + 8
    from sitl.world import ENCOUNTERS
    assert {f"{e}_{b}" for e in ENCOUNTERS for b in T.BEHAVIOURS} <= set(names)
    for name in names:
        case = L.get_case(name)
        assert case.tests and L.case_traffic(name)
        plan = L.case_plan(name)
        assert len(plan.buoy_ids) == len(L.LAYOUTS[case.layout].buoys)
    with pytest.raises(KeyError, match="did you mean 'head_on_give_way'"):
        L.get_case("head_on_giveway")


def test_the_shipped_scenario_files_are_the_librarys_cases(tmp_path):
    from sitl import scenario_library as L
    shipped = sorted((ROOT / "examples" / "scenarios").glob("*.yaml"))
    assert len(shipped) >= 4
    for path in shipped:
        s = load_scenario(path)
        assert list(s.resolve().obstacles) == L.case_traffic(path.stem)
        assert [b.id for b in s.buoys] == list(L.case_plan(path.stem).buoy_ids)
        assert (tmp_path / path.name).exists() is False
        written = L.write_case(path.stem, tmp_path)
        assert pathlib.Path(written).read_text() == path.read_text()


def test_a_random_case_is_written_as_a_scenario_file_that_loads_as_its_traffic(tmp_path):
    # the SITL bench flies random cases from the file write_case writes: it must place the same vessels
    from sitl import scenario_library as L
    case = L.random_cases(3, seed=7)[2]
    written = pathlib.Path(L.write_case(case, tmp_path))
    assert written.name == f"{case.name}.yaml" and (tmp_path / "missions" / f"{case.layout}.yaml").exists()
    s = load_scenario(written)
    assert list(s.resolve().obstacles) == L.case_traffic(case)
    assert [b.id for b in s.buoys] == list(L.case_plan(case).buoy_ids)


@pytest.mark.slow
def test_a_library_case_flown_in_the_closed_loop_with_the_shipped_policies():
    from runtime import constants as C
    from runtime.policy import load_policies
    from sitl import scenario_library as L
    from sitl.closed_loop import fly
    name = "left_crossing_give_way"
    f = fly(L.case_plan(name), load_policies(), traffic=L.case_traffic(name), max_time_s=L.get_case(name).max_time_s)
    assert f.completed
    assert any("gives way" in m for _, m in f.traffic_events)
    assert f.closest_by_vessel_m["V1"] > C.SAFETY_RADIUS_M and f.closest_vessel_m == f.closest_by_vessel_m["V1"]
    assert len(f.vessel_tracks["V1"]) > 10 and f.traffic_record["obstacles"][0]["behaviour"] == "give_way"
    assert min(f.closest_buoy_m.values()) >= C.SAFETY_RADIUS_M
