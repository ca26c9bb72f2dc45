"""CV and FIFO (the paper's algorithms) as registry entries, like any plugin's."""
from __future__ import annotations

from traffic_algos.algorithms.controllers import cv_control, fifo_control
from traffic_algos.algorithms.params import CVParams, FIFOParams
from traffic_algos.algorithms.registry import Algorithm

CV = Algorithm("cv", CVParams, cv_control,
               "constant velocity: repulsion + friction + target, normalised to v0 (paper eq. 7)")
FIFO = Algorithm("fifo", FIFOParams, fifo_control,
                 "first in, first out: braking target term scaled by alpha_fifo while another "
                 "agent is first in the impact zone (paper eq. 10)")
