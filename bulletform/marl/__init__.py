"""The formation envs for multi-agent RL libraries (the ``marl`` extra): TorchRL
(:mod:`~bulletform.marl.torchrl_env`)."""
