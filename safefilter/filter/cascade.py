"""A cascade of filters: the first one that verifies a command answers.

:class:`FilterCascade` tries its filters in order on the same nominal command and
observation and returns the first result that is ``PASSED`` or ``PROJECTED`` (a
command verified on that filter's barriers). When none verifies, the last filter's
result is returned, whatever its infeasibility policy made of it. The usual use is a
stricter condition with the plain one behind it — e.g. a T-CBF barrier checked over a
horizon of N steps (``TCBFBarrier(horizon=N)``), then the one-step barrier — so that
the one-step guarantee holds wherever the one-step condition can be met. Each filter
keeps its own state (``linearize_at="last"``, ``"hold"``); the result's message says
which filter answered.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from safefilter.errors import ConfigError
from safefilter.filter.results import FilterResult, FilterStatus

__all__ = ["FilterCascade"]

_VERIFIED = (FilterStatus.PASSED, FilterStatus.PROJECTED)


class FilterCascade:
    """Filters tried in order; the first verified result answers (module notes).

    Parameters
    ----------
    filters : sequence of SafetyFilter
        At least one; every filter must have the same command size ``n`` and the same
        barrier row names (results from any of them have the same keys).

    Raises
    ------
    ConfigError
        An empty sequence, or filters that differ in ``n`` or in their row names.
    """

    def __init__(self, filters: Sequence[Any]) -> None:
        self.filters = tuple(filters)
        if not self.filters:
            raise ConfigError("a FilterCascade needs at least one filter")
        n = {f.n for f in self.filters}
        keys = {tuple(k for b in f.barriers for k in b.row_keys) for f in self.filters}
        if len(n) != 1 or len(keys) != 1:
            raise ConfigError(
                f"the filters of a cascade must share the command size and the barrier row names, got {n} and {keys}"
            )
        self.n = n.pop()

    @property
    def barriers(self) -> tuple:
        """The first filter's barriers (their names are every filter's)."""
        return self.filters[0].barriers

    def reset(self) -> None:
        """Reset every filter."""
        for f in self.filters:
            f.reset()

    def filter(self, u_nom: Any, obs: Any) -> FilterResult:
        """The first verified result of the filters in order, else the last filter's result."""
        res = None
        for i, f in enumerate(self.filters):
            res = f.filter(u_nom, obs)
            if res.status in _VERIFIED:
                if i:
                    res.message = f"filter {i} of the cascade" + (f": {res.message}" if res.message else "")
                return res
        assert res is not None
        res.message = f"no filter of the cascade verified a command; the last's answer: {res.message}"
        return res
