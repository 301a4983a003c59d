"""Work units in parallel: worker processes on this machine, or tasks on a Ray cluster.

The drive collection (:func:`safefilter.data.collect.collect`: one unit per drive) and
the benchmark (:func:`safefilter.eval.runner.run_benchmark`: one unit per episode) hand
their units to an **executor** from :data:`EXECUTORS`:

* ``"process"`` — :class:`ProcessExecutor`: a spawn-context process pool on this machine
  (``--workers N``);
* ``"ray"`` — :class:`RayExecutor`: one Ray task per unit (``--ray [ADDRESS]``; needs the
  ``cluster`` extra, ``pip install -e '.[cluster]'``).

Both have one method, :meth:`Executor.run`, which yields a :class:`UnitResult` per unit
*as the units finish*, so the caller writes each result where it wrote it before (the
results file, the dataset) and draws its progress bar on this process;
:func:`in_order` puts them back in the units' order. A unit's result never depends on
where it ran: units are pure functions of their inputs (seeds included).

Failures
--------
A unit that raises a library error (:class:`~safefilter.errors.SafeFilterError`) has
given its answer: that error is its result (:attr:`UnitResult.error`), on either
executor, and it is not retried (it would raise again). On Ray, anything else — the
unit raised another exception, its worker process died, its node was lost — is
retried up to ``retries`` times; a unit still failing after that comes back as a
:class:`WorkUnitError` (a library error naming the cause and the attempts), so the
caller records and reports it like any failing unit: never dropped. The process
executor keeps today's behaviour: such an exception comes back as it was raised.

Results from elsewhere
----------------------
:attr:`Executor.remote` says whether results come from other machines (Ray); the
callers then check each like any other input before writing it (an episode record must
answer its own spec, a drive's arrays must fit the dataset schema). That guards against
a mismatched worker, not a hostile cluster: Ray moves results as pickles, and a Ray
cluster trusts every client that can reach it (see ``docs/cluster.md``).

Example (``"process"``; ``"ray"`` is used the same way):

>>> from safefilter.parallel import in_order, make_executor
>>> with make_executor("process", workers=2) as ex:
...     [r.value for r in in_order(ex.run(abs, [-3, 1, -2]))]
[3, 1, 2]
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import multiprocessing
import os
import socket
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, ClassVar

from safefilter.errors import ConfigError, SafeFilterError

__all__ = [
    "UnitResult",
    "WorkUnitError",
    "Executor",
    "ProcessExecutor",
    "RayExecutor",
    "EXECUTORS",
    "register_executor",
    "make_executor",
    "in_order",
    "require_ray",
    "init_ray",
    "RAY_EXTRA",
    "RAY_RETRIES",
]

logger = logging.getLogger(__name__)

RAY_EXTRA = "pip install -e '.[cluster]'"
"""What installs Ray for ``--ray`` (the ``cluster`` extra; ``pip install 'safefilter[cluster]'`` from a wheel)."""

RAY_RETRIES = 2
"""Default retries of a Ray task whose worker was lost or that raised something other than a library error."""


class WorkUnitError(SafeFilterError):
    """A work unit failed on every attempt, or its worker (or node) was lost and not recovered.

    The message names the cause (``"<ExceptionType>: <message>"``) and the number of attempts;
    the cause itself is ``__cause__`` where it came back.
    """


@dataclass(frozen=True)
class UnitResult:
    """What came back for one unit.

    Attributes
    ----------
    index : int
        Position of the unit in the items given to :meth:`Executor.run`.
    value : Any
        What the unit's function returned (None when it failed).
    error : BaseException or None
        Why it failed: the library error it raised, a :class:`WorkUnitError` (Ray, after its
        retries), or (process executor) the exception as raised.
    host : str or None
        Where it ran, where known (Ray).
    """

    index: int
    value: Any = None
    error: BaseException | None = None
    host: str | None = None


class Executor:
    """Runs a function over work units and yields their results as they finish.

    Use it as a context manager (Ray connects on entry and, where it started Ray,
    shuts it down on exit); leaving the ``with`` block while units are still running
    cancels them.
    """

    name: ClassVar[str] = ""
    remote: ClassVar[bool] = False
    """Whether results come from other machines (callers then check them like any other input)."""

    def __init__(self) -> None:
        self._runs: list[Generator[UnitResult, None, None]] = []

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop every run still going (their units are cancelled)."""
        while self._runs:
            self._runs.pop().close()

    def describe(self) -> str:
        """Where the units run, in words (for progress lines and reports)."""
        return self.name

    def run(
        self, fn: Callable[[Any], Any], items: Iterable[Any], *, initializer: Callable[[], None] | None = None
    ) -> Generator[UnitResult, None, None]:
        """``fn(item)`` for every item, in parallel: one :class:`UnitResult` per item, as each finishes.

        ``fn`` and ``initializer`` must be importable module-level functions (they travel by
        reference to other processes); ``initializer`` runs in each worker before its units.
        """
        gen = self._run(fn, list(items), initializer)
        self._runs.append(gen)
        return gen

    def _run(
        self, fn: Callable[[Any], Any], items: list[Any], initializer: Callable[[], None] | None
    ) -> Generator[UnitResult, None, None]:
        raise NotImplementedError


def _positive(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")
    return value


class ProcessExecutor(Executor):
    """A spawn-context :class:`concurrent.futures.ProcessPoolExecutor` of ``workers`` processes per run.

    An exception a unit raises comes back as it was raised (:attr:`UnitResult.error`);
    a worker that dies breaks the pool, and every unit not finished comes back with the
    pool's error.
    """

    name = "process"

    def __init__(self, workers: int = 1) -> None:
        super().__init__()
        self.workers = _positive(workers, "workers")

    def describe(self) -> str:
        return f"{self.workers} worker process(es)"

    def _run(
        self, fn: Callable[[Any], Any], items: list[Any], initializer: Callable[[], None] | None
    ) -> Generator[UnitResult, None, None]:
        if not items:
            return
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(self.workers, len(items)), mp_context=ctx, initializer=initializer
        ) as pool:
            pending: dict[Future, int] = {pool.submit(fn, item): i for i, item in enumerate(items)}
            try:
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in sorted(finished, key=pending.__getitem__):
                        i = pending.pop(fut)
                        error = fut.exception()
                        yield UnitResult(i, None if error is not None else fut.result(), error)
            finally:
                for fut in pending:
                    fut.cancel()


# ------------------------------------------------------------------------------------ Ray
def require_ray() -> Any:
    """The ``ray`` module, or a :class:`~safefilter.errors.ConfigError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(
            f"--ray needs the 'ray' package, which is not installed: {RAY_EXTRA} (the 'cluster' extra)"
        ) from exc
    return ray


@contextlib.contextmanager
def _loopback_only() -> Iterator[None]:
    """While a local Ray starts: every process it starts binds and advertises 127.0.0.1.

    Ray binds its servers to the node's IP address and replaces a loopback address given
    as ``_node_ip_address`` by the machine's routable one, unless it is told that this is
    no cluster (what it does on macOS and Windows): the environment variable its processes
    read, and the constant this process read when it imported Ray. Both are put back
    afterwards; :func:`init_ray` checks the result.
    """
    ray_constants: Any = None
    with contextlib.suppress(ImportError):  # another layout: the environment variable alone, and init_ray's check
        ray_constants = importlib.import_module("ray._private.ray_constants")
    saved_env = {k: os.environ.get(k) for k in ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "RAY_USAGE_STATS_ENABLED")}
    saved_flag = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    if ray_constants is not None:
        ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if ray_constants is not None:
            ray_constants.ENABLE_RAY_CLUSTER = saved_flag
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def init_ray(address: str | None = None, *, num_cpus: int | None = None) -> Any:
    """Connect this process to Ray: the cluster at ``address``, or a local Ray started for it.

    Parameters
    ----------
    address : str, optional
        A head node's ``HOST:PORT``, ``ray://HOST:10001`` (Ray Client) or ``"auto"`` (the
        cluster ``ray start`` runs on this machine). None: start a local Ray for this process,
        listening on the loopback interface only (127.0.0.1), without the dashboard.
    num_cpus : int, optional
        CPUs of the local Ray (None: all of this machine's); not used with ``address``.

    Returns
    -------
    The context ``ray.init`` returns.

    Raises
    ------
    ConfigError
        Ray is not installed (the message names the extra), the cluster cannot be reached,
        or the local Ray did not stay on the loopback interface (it is shut down again).
    """
    ray = require_ray()
    if num_cpus is not None:
        _positive(num_cpus, "num_cpus")
    if address:
        try:
            return ray.init(address=address)
        except Exception as exc:  # ConnectionError, ValueError, Ray's own
            raise ConfigError(f"cannot connect to the Ray cluster at {address!r}: {exc}") from exc
    with _loopback_only():
        ctx = ray.init(address="local", num_cpus=num_cpus, include_dashboard=False)
    info = getattr(ctx, "address_info", {}) or {}
    ip = str(info.get("node_ip_address", ""))
    if ip != "127.0.0.1":
        ray.shutdown()
        raise ConfigError(
            f"the local Ray came up on {ip or 'an unknown address'}, not on the loopback interface only; "
            "start a Ray on a private network yourself (ray start --head) and pass its address to --ray"
        )
    return ctx


@dataclass(frozen=True)
class _Answer:
    """What a Ray task returns: the unit's value, or the library error that is its answer."""

    value: Any
    error: BaseException | None
    host: str


def _ray_unit(fn: Callable[[Any], Any], item: Any, initializer: Callable[[], None] | None) -> _Answer:
    """The body of one Ray task (runs on a worker)."""
    if initializer is not None:
        initializer()
    try:
        value = fn(item)
    except SafeFilterError as exc:  # the unit's answer: not retried (it would raise again)
        return _Answer(None, exc, socket.gethostname())
    return _Answer(value, None, socket.gethostname())


class RayExecutor(Executor):
    """One Ray task per unit (one CPU each), results taken with ``ray.wait`` as they finish.

    Parameters
    ----------
    address : str, optional
        See :func:`init_ray` (None: a local Ray for this run). When this process is connected to
        Ray already (a notebook, a test), that connection is used as it is.
    workers : int, optional
        CPUs of the local Ray this executor starts (None: all of this machine's).
    retries : int
        Retries of a task whose worker or node was lost, or that raised something other
        than a library error (Ray's ``max_retries`` with ``retry_exceptions``).
    """

    name = "ray"
    remote = True

    def __init__(self, address: str | None = None, *, workers: int | None = None, retries: int = RAY_RETRIES) -> None:
        super().__init__()
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ConfigError(f"retries must be an integer >= 0, got {retries!r}")
        self.address = address or None
        self.workers = None if workers is None else _positive(workers, "workers")
        self.retries = retries
        self._started = False
        self._ray: Any = None

    def __enter__(self) -> RayExecutor:
        ray = require_ray()
        self._ray = ray
        if not ray.is_initialized():
            init_ray(self.address, num_cpus=None if self.address else self.workers)
            self._started = True
        return self

    def close(self) -> None:
        super().close()
        if self._started:
            self._ray.shutdown()
            self._started = False

    def describe(self) -> str:
        ray = self._ray or require_ray()
        if not ray.is_initialized():
            return "Ray (not connected)"
        cpus = ray.cluster_resources().get("CPU", 0)
        nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        where = f"the Ray cluster at {self.address}" if self.address else "Ray"
        return f"{where} ({nodes} node(s), {cpus:g} CPUs)"

    def _run(
        self, fn: Callable[[Any], Any], items: list[Any], initializer: Callable[[], None] | None
    ) -> Generator[UnitResult, None, None]:
        if not items:
            return
        ray = self._ray
        if ray is None or not ray.is_initialized():
            raise ConfigError("a RayExecutor runs inside its `with` block (it connects to Ray there)")
        task = ray.remote(_ray_unit).options(num_cpus=1, max_retries=self.retries, retry_exceptions=True)
        fn_ref = ray.put(fn)
        init_ref = ray.put(initializer)
        pending = {task.remote(fn_ref, item, init_ref): i for i, item in enumerate(items)}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    yield self._result(ray, i, ref)
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)

    def _result(self, ray: Any, i: int, ref: Any) -> UnitResult:
        attempts = self.retries + 1
        try:
            answer = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # the unit raised on every attempt
            cause = exc.cause if isinstance(getattr(exc, "cause", None), BaseException) else exc
            err = WorkUnitError(f"{type(cause).__name__}: {cause} (the Ray task failed on all {attempts} attempts)")
            err.__cause__ = cause
            logger.error("work unit %d: %s", i, err)
            return UnitResult(i, None, err)
        except ray.exceptions.RayError as exc:  # its worker or node was lost (or its result)
            err = WorkUnitError(
                f"{type(exc).__name__}: {exc} (the Ray task was lost and not recovered in {attempts} attempts)"
            )
            err.__cause__ = exc
            logger.error("work unit %d: %s", i, err)
            return UnitResult(i, None, err)
        if not isinstance(answer, _Answer):
            return UnitResult(i, None, WorkUnitError(f"a Ray task returned a {type(answer).__name__}, not a result"))
        return UnitResult(i, answer.value, answer.error, answer.host)


# ------------------------------------------------------------------------------------ registry
EXECUTORS: dict[str, Callable[..., Executor]] = {}
"""Executor name → factory (keyword arguments: see :func:`make_executor`)."""


def register_executor(name: str, factory: Callable[..., Executor]) -> None:
    """Add (or replace) an executor."""
    EXECUTORS[name] = factory


def make_executor(name: str, **options: Any) -> Executor:
    """The executor ``name`` of :data:`EXECUTORS` with its options.

    ``"process"``: ``workers``; ``"ray"``: ``address``, ``workers`` (the local Ray's CPUs), ``retries``.
    """
    try:
        factory = EXECUTORS[name]
    except KeyError:
        raise ConfigError(f"unknown executor {name!r}; choose from {sorted(EXECUTORS)}") from None
    return factory(**options)


register_executor("process", ProcessExecutor)
register_executor("ray", RayExecutor)


def in_order(results: Iterable[UnitResult]) -> Iterator[UnitResult]:
    """``results`` in their units' order (index 0, 1, ...), each as soon as every one before it is there."""
    held: dict[int, UnitResult] = {}
    nxt = 0
    for r in results:
        held[r.index] = r
        while nxt in held:
            yield held.pop(nxt)
            nxt += 1
