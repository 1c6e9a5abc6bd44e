"""High-level policies (scripted state machines, Stable-Baselines3 agents) for the envs.

Nothing here yet: the policies issue builds on the environments.
"""
