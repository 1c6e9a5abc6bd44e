"""Gymnasium environments stepped in PyBullet on top of taskstack (see the environment issue).

Importing this package is cheap: no simulator connection, no URDF parsing.
Nothing is registered yet.
"""
