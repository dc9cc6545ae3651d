"""usv-calibrate on ArduRover SITL itself: the profile it measures against the SITL motorboat's
own equations (libraries/SITL/SIM_Sailboat.cpp, docs/interfaces.md): turning-circle diameter
1.8·sin 35°/sin(35°·s) m at steering s and yaw rate 2·v/d, so for small s the yaw rate is
v·s·2·(35°·π/180)/(1.8·sin 35°) = 1.183·v·s, i.e. K = 1.183/(π/2) = 0.753 /(m·rad) per radian of
the runtime's rudder (full steering = π/2), with no yaw inertia (T ≈ 0, SITL's ~0.08 s lag)."""

import subprocess
import sys

import pytest
import yaml

from sitl.ardurover import ArduRoverSitl
from sitl_support import SITL_SPEEDUP, assert_no_leftovers, my_children, require_sitl

pytestmark = pytest.mark.sitl


@pytest.mark.timeout(300)
def test_usv_calibrate_measures_the_sitl_motorboat(tmp_path):
    require_sitl()
    before = my_children()
    with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path / "sitl", params={"SIM_WAVE_ENABLE": 0}) as sitl:
        result = subprocess.run([sys.executable, "-m", "runtime.calibrate", "--link", sitl.serial0, "--arm", "--out",
                                 str(tmp_path / "v.yaml")], capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    profile = yaml.safe_load((tmp_path / "v.yaml").read_text())
    assert profile["rudder_gain_per_m"] == pytest.approx(0.753, rel=0.15), profile
    assert profile["yaw_time_constant_s"] <= 0.3, profile
    assert 1.8 <= profile["cruise_speed_mps"] <= 2.2     # sqrt(0.2·(servo3 − 1500)) at rc 1550 → servo 1520: 2.0 m/s
    assert_no_leftovers(before)
