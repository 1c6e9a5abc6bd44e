"""Gymnasium environments stepped in PyBullet on top of taskstack (the environment issue).

So far: :mod:`envs.world`, the thin PyBullet wrapper (robot from the same URDF
as taskstack's model, torque control, obstacle markers, headless rendering).
No environment is registered yet. Importing this package is cheap: PyBullet
is imported only when a world is created.
"""
