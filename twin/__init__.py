"""twin: the simulated Lighthouse V1 system - base stations, photodiode optics, occlusion
against a MuJoCo scene, and the board's pulse records with their ground truth."""
from .board import PULSE_DTYPE, board
from .faults import Faults
from .pulses import KINDS, TRUTH_DTYPE
from .simulate import NodeTruth, SimResult, expected_angles, simulate
from .truthfile import write_pulse_truth

__all__ = ["simulate", "SimResult", "NodeTruth", "Faults", "expected_angles", "PULSE_DTYPE",
           "TRUTH_DTYPE", "KINDS", "board", "write_pulse_truth"]
