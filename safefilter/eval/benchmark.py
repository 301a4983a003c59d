"""The benchmark: testbeds × planners → one episode record each, in parallel, resumable.

This module gathers the benchmark's public names from the rooms that hold them:

* :mod:`safefilter.nominal.registry` — the planner registry (:data:`PLANNERS`,
  :class:`PlannerContext`, :func:`register_planner`, :func:`build_planner`, ...);
* :mod:`safefilter.eval.planners` — the planners table (``tcbf``,
  ``rollpitch``, the ablations; :data:`PLANNER_ORDER`, :data:`FILTER_POLICY`);
* :mod:`safefilter.eval.testbeds` — :class:`TestbedSpec`, :func:`generated_testbeds`,
  :func:`load_testbed`;
* :mod:`safefilter.eval.runner` — :class:`EpisodeSpec`, :func:`run_episode_spec`,
  :func:`run_benchmark` and what a record holds;
* :mod:`safefilter.eval.records` — the results file (:func:`load_records`, :func:`append_record`).
"""

from safefilter.eval import planners, records, runner, testbeds
from safefilter.eval.planners import *  # noqa: F403
from safefilter.eval.records import *  # noqa: F403
from safefilter.eval.runner import *  # noqa: F403
from safefilter.eval.testbeds import *  # noqa: F403

__all__ = [*planners.__all__, *testbeds.__all__, *runner.__all__, *records.__all__]
