"""Training: gymnasium environments over the simulated world, rewards of the paper, PPO,
the LOS baseline and the training/evaluation command lines. Importing it registers the
environments ``usv/GoalNav-v0``, ``usv/CircleNav-v0`` and ``usv/Avoid-v0`` with gymnasium
(where gymnasium is installed: the runtime-only install has none, and the command lines then
say which extra to install, :mod:`training.extra`)."""

try:
    import gymnasium as _gym
except ModuleNotFoundError:   # the runtime-only install: nothing to register with
    _gym = None

for _id, _entry in (("usv/GoalNav-v0", "training.envs:GoalNavEnv"), ("usv/CircleNav-v0", "training.envs:CircleNavEnv"),
                    ("usv/Avoid-v0", "training.envs:AvoidEnv")):
    if _gym is not None and _id not in _gym.registry:
        _gym.register(id=_id, entry_point=_entry)
