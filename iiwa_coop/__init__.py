"""iiwa-coop: KUKA iiwa arms carrying one payload under distributed RNN control.

Implements "Cooperative Kinematic Control for Multiple Redundant Manipulators Under
Partially Known Information Using Recurrent Neural Network" (IEEE Access, 2020) in MuJoCo.
"""

from __future__ import annotations

import os

# Offscreen rendering needs the GL backend chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
