"""Training: gymnasium environments over the simulated world, rewards of the paper, PPO,
the LOS baseline and the training/evaluation command lines. Importing it registers the
environments ``usv/GoalNav-v0``, ``usv/CircleNav-v0`` and ``usv/Avoid-v0`` with gymnasium."""

import gymnasium as _gym

for _id, _entry in (("usv/GoalNav-v0", "training.envs:GoalNavEnv"), ("usv/CircleNav-v0", "training.envs:CircleNavEnv"),
                    ("usv/Avoid-v0", "training.envs:AvoidEnv")):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=_entry)
