"""Planar arm kinematics and dynamics, cooperative kineto-statics of two arms holding
one object, the fifth-order timing law and the case-study parameters (no ROS)."""
from .kernel_cache import use_kernel_cache

use_kernel_cache()      # before any kernel of this project is compiled or loaded

from .cooperative import ELBOW_SIGNS, JOINT_NAMES, CooperativeModel
from .parameters import CaseStudyParameters, ParameterError, load_parameter_file
from .planar_arm import PlanarArm
from .trajectory import QuinticSegment, quintic_timing

__all__ = ["CooperativeModel", "CaseStudyParameters", "ParameterError", "PlanarArm",
           "QuinticSegment", "quintic_timing", "load_parameter_file", "JOINT_NAMES",
           "ELBOW_SIGNS"]
