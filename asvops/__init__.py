"""asvops: field software for over-actuated autonomous surface vessels.

Implements Feemster & Esposito's framework (bang-bang thrust-feasible trajectories, adaptive tracking control,
bounded thrust allocation) with serial device drivers, mock devices and MCAP recording.
"""

__version__ = "0.1.0"
