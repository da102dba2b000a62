"""panda-gym's Franka Emika Panda tasks on MJX (:mod:`envs.panda.base`, :mod:`envs.panda.tasks`),
with PyBullet's inverse kinematics in JAX (:mod:`envs.panda.ik`)."""
