"""jaxher: DDPG + Hindsight Experience Replay, jitted end to end on the accelerator.

Importing jaxher has no side effects: no device is queried, nothing is compiled,
downloaded or written.
"""

__version__ = "0.1.0.dev0"
