"""PPO training of the agents with rsl-rl: the (world, agent)-row adapter, the runner, checkpoints."""
