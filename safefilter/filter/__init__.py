"""The safety filter: barrier rows → QP → solve → verify → policy.

=====================  ==============================================================
module                 owns
=====================  ==============================================================
``results``            :class:`FilterStatus`, :class:`FilterResult`, :class:`BatchFilterResult`
``conflict``           :func:`find_conflict`: why a QP is infeasible (:class:`Conflict`, an IIS)
``exact``              the exact-row path (barriers affine in u): rows, working set, one QP
``policies``           :class:`PolicyContext`, :class:`PolicyOutcome`, the policy registry
``rows``               the cut row of a linearized condition (written once)
``solving``            the filter's backends and their declared fast paths
``engine``             the one cutting-plane loop for ``filter`` and ``filter_batch``
``config``             construction checks
``safety_filter``      :class:`SafetyFilter` (see its module notes for the semantics)
``cascade``            :class:`FilterCascade`: filters tried in order, the first verified answer
``layer``              :class:`SafetyLayer`: the filter as a differentiable ``torch.nn.Module``
=====================  ==============================================================
"""

from safefilter.filter.cascade import FilterCascade
from safefilter.filter.conflict import Conflict, find_conflict
from safefilter.filter.layer import SafetyLayer
from safefilter.filter.policies import (
    INFEASIBILITY_POLICIES,
    Policy,
    PolicyContext,
    PolicyOutcome,
    register_policy,
)
from safefilter.filter.results import BatchFilterResult, FilterResult, FilterStatus, FilterTimings
from safefilter.filter.safety_filter import SafetyFilter

__all__ = [
    "SafetyFilter",
    "SafetyLayer",
    "FilterCascade",
    "FilterResult",
    "BatchFilterResult",
    "FilterStatus",
    "FilterTimings",
    "Conflict",
    "find_conflict",
    "PolicyContext",
    "PolicyOutcome",
    "Policy",
    "INFEASIBILITY_POLICIES",
    "register_policy",
]
