"""The controller node's law from its parameters (ROS-free): ``control_law`` on the
nominal model with the shared gains, tried once at the initial configuration."""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from coop_model.cooperative import CooperativeModel
from coop_model.parameters import CaseStudyParameters, ParameterError

from .controller_core import LawRefused, law_output
from .laws import ControlLaw, Measurement, Reference, UnknownLawError, make_law

__all__ = ["law_from_parameters"]



def law_from_parameters(values: Mapping[str, Any], model: CooperativeModel | None = None) -> ControlLaw:
    """The law ``values["control_law"]`` with the gains of ``values`` on ``model`` (None:
    the nominal model of ``values``), reset; a ParameterError names the parameter.

    One evaluation at the initial configuration compiles the law's kernels before the
    first state arrives (a first-call compile of a second or more would make a
    lock-step simulator time out) and rejects a law that cannot run."""
    shared = CaseStudyParameters.for_graph(values)
    try:
        law = make_law(values["control_law"], model or CooperativeModel.from_parameters(shared),
                       shared.gains, control_period=shared.control_period)
    except UnknownLawError as exc:
        raise ParameterError(f"parameter 'control_law': {exc}") from None
    q0 = shared.initial_joint_positions
    zeros = np.zeros_like(q0)
    try:
        law_output(law, Measurement(q0, zeros, np.zeros((2, 3))), Reference(q0, zeros, zeros),
                   "at the initial configuration")
    except LawRefused as exc:
        raise ParameterError(f"parameter 'control_law': {exc}") from None
    law.reset()
    return law
