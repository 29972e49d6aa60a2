"""The stable-baselines3 backend: restriction envs, PPO learners, critic-only evaluation."""
