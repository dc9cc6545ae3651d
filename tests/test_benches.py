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
                                                      "--radar-faults", "dropout=0.2,seed={seed}"])])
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
