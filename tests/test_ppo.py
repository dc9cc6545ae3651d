"""PPO pieces against hand computations, and a smoke training run of the whole loop."""

import csv
import dataclasses
import math

import numpy as np
import pytest
import torch

from training import networks as N
from training import ppo
from training.ppo import PPOConfig, RunningMeanStd, compute_gae, load_policy
from training.train_cli import main as train_main


def test_gae_against_hand_values():
    g, lam = 0.9, 0.5
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    d = torch.tensor([[0.0], [1.0], [0.0]])   # episode ends after step 1
    nv = torch.tensor([2.0])
    # by hand: δ2 = 2 + 0.9·2 − 1.5 = 2.3, A2 = 2.3
    #          δ1 = 0 − 1.0 = −1.0 (done: no successor), A1 = −1.0
    #          δ0 = 1 + 0.9·1.0 − 0.5 = 1.4, A0 = 1.4 + 0.45·(−1.0) = 0.95
    adv = compute_gae(r, v, d, nv, g, lam)
    assert adv[:, 0].tolist() == pytest.approx([0.95, -1.0, 2.3])


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, (n, 3)) for n in (5, 50, 1, 20)]
    rms = RunningMeanStd((3,))
    for b in batches:
        rms.update(b)
    allx = np.concatenate(batches)
    np.testing.assert_allclose(rms.mean, allx.mean(0), rtol=1e-4)
    np.testing.assert_allclose(rms.var, allx.var(0), rtol=1e-3)


def test_beta_mode_maps_to_the_rudder_range():
    alpha, beta = torch.tensor([2.0, 3.0, 1.5]), torch.tensor([2.0, 1.5, 3.0])
    mode = N.beta_mode(alpha, beta)
    assert mode.tolist() == pytest.approx([0.5, 2 / 2.5, 0.5 / 2.5])
    assert N.unit_to_rudder(mode).tolist() == pytest.approx([0.0, 0.6 * math.pi / 2, -0.6 * math.pi / 2])
    assert N.rudder_to_unit(N.unit_to_rudder(mode)).tolist() == pytest.approx(mode.tolist())
    a, b = N.beta_params(torch.tensor([[-50.0, 50.0]]))
    assert a.item() > 1.0 and b.item() > 1.0


def test_networks_shapes_and_bounded_output():
    nav = N.NavActorCritic(4)
    out = nav.deterministic_rudder(torch.randn(7, 4) * 100)
    assert out.shape == (7, 1) and out.abs().max() <= math.pi / 2
    for size in (32, 64, 256):
        av = N.AvoidActorCritic(size)
        img = torch.randint(0, 255, (2, 1, size, size), dtype=torch.uint8)
        assert av.trunk(img.float()).shape == (2, 4 * 4 * 64)
        assert av.deterministic_rudder(img, torch.randn(2, 6)).shape == (2, 1)


@pytest.mark.parametrize("task", ["circle", "avoid"])
def test_smoke_training_runs_checkpoints_and_resumes(tmp_path, task):
    out = tmp_path / task
    steps = 1024 if task == "circle" else 256
    args = [task, "--steps", str(steps), "--n-envs", "4", "--out", str(out), "--quiet", "--threads", "1",
            "--checkpoint-every", "1", "--image-size", "32"]
    assert train_main(args) == 0
    assert (out / "checkpoint.pt").exists() and (out / "reward_curve.png").stat().st_size > 1000
    assert train_main(args) == 2      # refuses to overwrite silently
    assert train_main([*args[:2], str(2 * steps), *args[3:], "--resume"]) == 0
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert int(rows[-1]["global_step"]) == 2 * steps
    model, cfg, ckpt = load_policy(out / "checkpoint.pt")
    assert ckpt["global_step"] == 2 * steps and cfg.task == task
    assert [r["from_global_step"] for r in ckpt["extra"]["resumes"]] == [steps]


def test_resume_keeps_the_checkpoints_provenance(tmp_path):
    """What a checkpoint carries in ``extra`` (usv-distill's record, say) survives a PPO resume,
    which appends itself to ``extra["resumes"]``."""
    out = tmp_path / "avoid"
    base = ["avoid", "--n-envs", "4", "--out", str(out), "--quiet", "--threads", "1", "--checkpoint-every", "1",
            "--image-size", "16"]
    assert train_main([*base, "--steps", "256"]) == 0              # one 4 × 64 buffer per update
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ckpt["extra"] == {}
    ckpt["extra"] = {"distillation": {"command": "usv-distill --teacher t.pt"}}
    torch.save(ckpt, out / "checkpoint.pt")
    assert train_main([*base, "--steps", "512", "--resume"]) == 0
    assert train_main([*base, "--steps", "768", "--resume"]) == 0
    extra = torch.load(out / "checkpoint.pt", weights_only=False)["extra"]
    assert extra["distillation"] == {"command": "usv-distill --teacher t.pt"}
    assert [r["from_global_step"] for r in extra["resumes"]] == [256, 512]
    assert extra["resumes"][-1]["config"]["total_steps"] == 768
    from export import to_onnx as X
    rec = X.export_policy(out / "checkpoint.pt", tmp_path / "avoid.onnx", parity_samples=10)
    assert rec["distillation"]["command"] == "usv-distill --teacher t.pt"
    assert [r["from_global_step"] for r in rec["resumes"]] == [256, 512]
    assert rec["resumes"][-1]["training_command"].startswith("usv-train avoid --seed 1 --steps 768 ")
    assert rec["resumes"][-1]["training_command"].endswith(" --resume")


def test_resume_keeps_the_checkpoints_settings(tmp_path):
    out = tmp_path / "circle"
    base = ["circle", "--n-envs", "4", "--out", str(out), "--quiet", "--threads", "1", "--checkpoint-every", "1"]
    assert train_main([*base, "--steps", "512", "--orbit-radius-range", "3,12"]) == 0
    # resuming without repeating --orbit-radius-range must not silently drop it
    assert train_main([*base, "--steps", "1024", "--resume"]) == 0
    _, cfg, ckpt = load_policy(out / "checkpoint.pt")
    assert tuple(cfg.orbit_radius_range_m) == (3.0, 12.0) and ckpt["global_step"] == 1024


def test_learning_rate_and_seed_flags_and_resume_may_change_them(tmp_path, capsys):
    out = tmp_path / "avoid"
    base = ["avoid", "--n-envs", "2", "--image-size", "16", "--out", str(out), "--quiet", "--threads", "1",
            "--checkpoint-every", "1"]
    assert train_main([*base, "--steps", "128", "--learning-rate", "3e-4"]) == 0
    assert load_policy(out / "checkpoint.pt")[1].learning_rate == 3e-4
    assert train_main([*base, "--steps", "256", "--resume", "--learning-rate", "5e-5"]) == 0
    _, cfg, ckpt = load_policy(out / "checkpoint.pt")
    assert cfg.learning_rate == 5e-5 and ckpt["global_step"] == 256 and cfg.seed == 1
    assert train_main([*base, "--steps", "384", "--resume", "--seed", "7"]) == 0
    assert load_policy(out / "checkpoint.pt")[1].seed == 7
    assert train_main([*base, "--steps", "512", "--resume"]) == 0      # a resume without --seed keeps 7
    assert load_policy(out / "checkpoint.pt")[1].seed == 7
    with pytest.raises(SystemExit):
        train_main([*base, "--steps", "256", "--resume", "--learning-rate", "-1"])
    assert "--learning-rate must be positive" in capsys.readouterr().err


def test_encounter_weights_reach_the_avoidance_env(tmp_path, capsys):
    from training.avoid_env import HEAD_ON, LEFT_CROSSING

    from training.ppo import make_env

    cfg = PPOConfig.for_task("avoid", n_envs=64, image_size_px=16, encounter_weights=(0, 1, 0, 1))
    env = make_env(cfg)
    env.reset(seed=0)
    assert set(env.encounter.tolist()) == {HEAD_ON, LEFT_CROSSING}
    out = tmp_path / "avoid"
    base = ["avoid", "--n-envs", "2", "--image-size", "16", "--out", str(out), "--quiet", "--threads", "1"]
    assert train_main([*base, "--steps", "128", "--encounter-weights", "1,2,1,1"]) == 0
    assert tuple(load_policy(out / "checkpoint.pt")[1].encounter_weights) == (1, 2, 1, 1)
    with pytest.raises(SystemExit):
        train_main([*base, "--steps", "256", "--resume", "--encounter-weights", "1,2,1"])
    assert "four non-negative numbers" in capsys.readouterr().err


def test_snapshots_and_nominal_fraction_are_kept_and_resumable(tmp_path):
    out = tmp_path / "circle"
    base = ["circle", "--n-envs", "4", "--out", str(out), "--quiet", "--threads", "1", "--checkpoint-every", "1"]
    # buffer 4 × 128 = 512 steps per update: snapshots every 1024 steps at 1024 and 2048
    assert train_main([*base, "--steps", "1536", "--orbit-radius-range", "3,12", "--snapshot-every", "1024"]) == 0
    assert sorted(p.name for p in out.glob("checkpoint_*.pt")) == ["checkpoint_1024.pt"]
    assert train_main([*base, "--steps", "2048", "--resume", "--orbit-radius-nominal-fraction", "0.5"]) == 0
    assert sorted(p.name for p in out.glob("checkpoint_*.pt")) == ["checkpoint_1024.pt", "checkpoint_2048.pt"]
    _, cfg, ckpt = load_policy(out / "checkpoint.pt")
    assert cfg.orbit_radius_nominal_fraction == 0.5 and tuple(cfg.orbit_radius_range_m) == (3.0, 12.0)
    assert load_policy(out / "checkpoint_1024.pt")[2]["global_step"] == 1024


def test_orbit_rudder_limit_reaches_the_circle_env_and_may_change_on_resume(tmp_path):
    from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION
    from training.ppo import make_env

    assert make_env(PPOConfig.for_task("circle", n_envs=2)).orbit_rudder_limit_fraction == ORBIT_RUDDER_LIMIT_FRACTION
    assert make_env(PPOConfig.for_task("goal", n_envs=2)).orbit_rudder_limit_fraction is None
    out = tmp_path / "circle"
    base = ["circle", "--n-envs", "2", "--out", str(out), "--quiet", "--threads", "1", "--checkpoint-every", "1"]
    assert train_main([*base, "--steps", "256", "--orbit-rudder-limit", "none"]) == 0
    assert load_policy(out / "checkpoint.pt")[1].orbit_rudder_limit_fraction is None
    assert train_main([*base, "--steps", "512", "--resume"]) == 0                 # kept without the flag
    assert load_policy(out / "checkpoint.pt")[1].orbit_rudder_limit_fraction is None
    assert train_main([*base, "--steps", "768", "--resume", "--orbit-rudder-limit", "0.6"]) == 0
    assert load_policy(out / "checkpoint.pt")[1].orbit_rudder_limit_fraction == 0.6
    assert train_main([*base, "--steps", "1024", "--resume", "--orbit-rudder", "0.5"]) == 0   # an abbreviation too
    assert load_policy(out / "checkpoint.pt")[1].orbit_rudder_limit_fraction == 0.5


@pytest.mark.parametrize("field", ["slow_hull_fraction", "short_contact_fraction"])
def test_avoidance_curriculum_reaches_the_env_and_may_change_on_resume(tmp_path, capsys, field):
    from training.ppo import make_env

    flag = "--" + field.replace("_", "-")
    assert getattr(make_env(PPOConfig.for_task("avoid", n_envs=2, image_size_px=16, **{field: 0.4})), field) == 0.4
    out = tmp_path / "avoid"
    base = ["avoid", "--n-envs", "2", "--image-size", "16", "--out", str(out), "--quiet", "--threads", "1"]
    assert train_main([*base, "--steps", "128"]) == 0
    assert getattr(load_policy(out / "checkpoint.pt")[1], field) == 0.0
    assert train_main([*base, "--steps", "256", "--resume", flag, "0.3"]) == 0
    assert getattr(load_policy(out / "checkpoint.pt")[1], field) == 0.3
    with pytest.raises(SystemExit):
        train_main([*base, "--steps", "384", "--resume", flag, "2"])
    assert f"{flag} must lie in [0, 1]" in capsys.readouterr().err


def test_resume_may_change_the_buffer_and_the_step_budget_still_ends_the_run(tmp_path, capsys):
    out = tmp_path / "avoid"
    base = ["avoid", "--image-size", "16", "--out", str(out), "--quiet", "--threads", "1", "--checkpoint-every", "1"]
    # 2 envs × 64 steps = 128 per update: two updates
    assert train_main([*base, "--n-envs", "2", "--steps", "256"]) == 0
    # a 4 × 64 = 256 buffer from here on: (768 − 256) / 256 = two more updates
    assert train_main([*base, "--n-envs", "4", "--minibatch-size", "64", "--steps", "768", "--resume"]) == 0
    _, cfg, ckpt = load_policy(out / "checkpoint.pt")
    assert (cfg.n_envs, cfg.num_steps, cfg.minibatch_size) == (4, 64, 64)
    assert ckpt["global_step"] == 768 and ckpt["update"] == 4
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["global_step"]) for r in rows] == [128, 256, 512, 768]
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    # linear annealing in steps: the last update starts at 512 of 768 steps, lr = 2e-4 · (1 − 512/768)
    assert float(rows[-1]["lr"]) == pytest.approx(2e-4 / 3)
    assert float(rows[0]["lr"]) == pytest.approx(2e-4)
    with pytest.raises(SystemExit):
        train_main([*base, "--steps", "1024", "--resume", "--num-steps", "0"])
    assert "--num-steps must be a positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):                    # 4 × 64 = 256 is not a multiple of 100
        train_main([*base, "--steps", "1024", "--resume", "--minibatch-size", "100"])
    assert "is not a multiple of --minibatch-size 100" in capsys.readouterr().err


def test_widened_critic_keeps_its_values_and_the_actor_is_untouched():
    """A symmetric critic given zero-weight privileged inputs computes the same values whatever
    those inputs hold; the actor's rudder does not depend on them at all."""
    from training import networks as N

    torch.manual_seed(0)
    sym = N.AvoidActorCritic(16)
    opt = torch.optim.Adam(sym.parameters())
    obs = {"radar_image": torch.randint(0, 255, (5, 1, 16, 16), dtype=torch.uint8), "motion": torch.randn(5, 6)}
    sym.value(obs).sum().backward()        # moments to widen
    opt.step()
    names = [n for n, _ in sym.named_parameters()]
    state, opt_state = N.widen_critic_inputs(sym.state_dict(), opt.state_dict(), names, 9)
    asym = N.AvoidActorCritic(16, critic_state_dim=9)
    asym.load_state_dict(state)
    opt2 = torch.optim.Adam(asym.parameters())
    opt2.load_state_dict(opt_state)
    priv = {**obs, "critic_state": torch.randn(5, 9) * 5}
    with torch.no_grad():
        assert torch.allclose(asym.value(priv), sym.value(obs))
        assert torch.equal(asym.deterministic_rudder(obs["radar_image"], obs["motion"]),
                           sym.deterministic_rudder(obs["radar_image"], obs["motion"]))
    # the optimizer steps on the widened shapes, and the new columns start to learn
    asym.value(priv).sum().backward()
    opt2.step()
    assert asym.critic.out.weight[:, -9:].abs().sum() > 0


def test_privileged_critic_switched_on_at_resume_trains_and_cannot_be_dropped(tmp_path):
    from training.avoid_env import CRITIC_STATE_DIM

    out = tmp_path / "avoid"
    base = ["avoid", "--n-envs", "2", "--image-size", "16", "--out", str(out), "--quiet", "--threads", "1"]
    assert train_main([*base, "--steps", "128"]) == 0
    assert train_main([*base, "--steps", "256", "--resume", "--privileged-critic"]) == 0
    model, cfg, _ = load_policy(out / "checkpoint.pt")
    assert cfg.privileged_critic and model.critic_state_dim == CRITIC_STATE_DIM
    assert train_main([*base, "--steps", "384", "--resume"]) == 0          # stays on without the flag
    assert load_policy(out / "checkpoint.pt")[1].privileged_critic
    # the library refuses to resume it with a symmetric critic (the CLI cannot ask for that)
    cfg_off = PPOConfig(**{**dataclasses.asdict(cfg), "privileged_critic": False, "total_steps": 512})
    with pytest.raises(ValueError, match="cannot be dropped"):
        ppo.train(cfg_off, tmp_path / "elsewhere", resume=out / "checkpoint.pt", progress=False)


def test_every_config_field_has_a_flag_with_the_fields_default():
    """usv-train's flags are generated from PPOConfig: one per field (the task is the positional
    argument), each defaulting to the field's own default."""
    from training import train_cli

    actions = {a.dest: a for a in train_cli.build_parser()._actions}
    assert actions["task"].choices == ("goal", "circle", "avoid") and not actions["task"].option_strings
    for f in dataclasses.fields(PPOConfig):
        if f.name == "task":
            continue
        assert f.name in actions, f"PPOConfig.{f.name} has no usv-train flag"
        assert actions[f.name].option_strings, f.name
        assert actions[f.name].default == f.default, f.name
    assert actions["checkpoint_every"].default == PPOConfig().checkpoint_every == 20


def test_flag_values_reach_the_config():
    from training import train_cli

    def config(*argv):
        ap, args, given = train_cli.parse(list(argv))
        return train_cli.resolve_config(ap, args, given, checkpoint=None)

    cfg = config("goal", "--gamma", "0.95", "--no-anneal-lr", "--target-kl", "0.02", "--ent-coef", "0.01",
                 "--actuation-delay-range", "0,0.15", "--steps", "5000", "--threads", "3", "--no-randomise")
    assert cfg == PPOConfig(task="goal", gamma=0.95, anneal_lr=False, target_kl=0.02, ent_coef=0.01,
                            actuation_delay_range_s=(0.0, 0.15), total_steps=5000, torch_threads=3,
                            randomise_vessel=False)
    # flags not given keep the task's own defaults (Table 2, avoidance column)
    cfg = config("avoid", "--clip-value-loss", "--epochs", "4")
    assert (cfg.clip_coef, cfg.num_steps, cfg.minibatch_size, cfg.total_steps, cfg.epochs) == (0.1, 64, 128, 800_000, 4)
    assert config("circle", "--orbit-rudder-limit", "none").orbit_rudder_limit_fraction is None
    assert config("circle").orbit_rudder_limit_fraction == 0.75
    with pytest.raises(SystemExit):
        config("goal", "--epochs", "0")


def test_resume_refuses_to_change_a_kept_hyperparameter(tmp_path, capsys):
    out = tmp_path / "avoid"
    base = ["avoid", "--n-envs", "2", "--image-size", "16", "--out", str(out), "--quiet", "--threads", "1"]
    assert train_main([*base, "--steps", "128"]) == 0
    with pytest.raises(SystemExit):
        train_main([*base, "--steps", "256", "--resume", "--gamma", "0.9"])
    assert "--gamma cannot change on --resume" in capsys.readouterr().err
