"""Where tasks run: this process, a local Dask cluster, or a running Dask cluster.

Dask distributed is the one execution engine of every command that runs many independent tasks
(several recordings, ``simulate --seeds``, ``design``'s optimiser starts).  :class:`Engine` says
where:

- ``Engine(jobs=1)``: every task in this process, one after the other (no cluster at all);
- ``Engine(jobs=N)``, N > 1: a local cluster of N single-threaded worker processes that the command
  starts and stops itself (the embedded default: nothing to set up);
- ``Engine(cluster="tcp://HOST:PORT")`` or ``Engine(cluster="scheduler.json")``: the same tasks sent
  to a running cluster (``dask scheduler`` and ``dask worker``, or dask-jobqueue); its workers must
  see the inputs and outputs at the same paths (a shared file system).

:func:`run_tasks` submits one Dask task per item with ``pure=False`` and retries, so a task whose
worker is lost runs again on another worker; results come back as they complete and are returned
in the order of the tasks.  A task's result never depends on the worker that ran it: tasks carry
everything they use (their seeds are derived from the run's seed and the task by the caller).
Ctrl-C (or SIGTERM, as :class:`KeyboardInterrupt`) cancels every task of the run before it
propagates.  Dask is imported only when a cluster is used.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from .errors import IscrFusionError

R = TypeVar("R")

CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a ``--cluster`` scheduler to answer [s]."""
RETRIES = 2
"""Times a task that raised (a lost worker is rescheduled by the scheduler itself) is tried again."""
WORKER_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Thread counts the local cluster's workers get as 1 unless the user set them: N single-threaded
processes already use N cores, and more BLAS or OpenMP threads only contend for them."""


class ClusterError(IscrFusionError):
    """The cluster cannot be reached or started, or it lost the run."""


@dataclass(frozen=True)
class Engine:
    """Where the tasks of one run go.

    Parameters
    ----------
    jobs : worker processes of the local cluster (1: no cluster, tasks run in this process).
    cluster : address ``tcp://HOST:PORT`` (any Dask protocol) or the path of a scheduler file of a
        running cluster; overrides ``jobs``.
    timeout_s : how long to wait for that scheduler [s].
    """

    jobs: int = 1
    cluster: str | None = None
    timeout_s: float = CONNECT_TIMEOUT_S

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise IscrFusionError(f"--jobs must be at least 1, got {self.jobs}")

    @property
    def distributed(self) -> bool:
        """Whether the tasks run on Dask workers (else in this process)."""
        return self.cluster is not None or self.jobs > 1

    def describe(self) -> str:
        """``1 job``, ``N jobs`` or ``cluster ADDRESS`` for the summary line."""
        if self.cluster is not None:
            return f"cluster {self.cluster}"
        return f"{self.jobs} job" + ("s" if self.jobs > 1 else "")


IN_PROCESS = Engine()
"""Every task in this process, one after the other (``--jobs 1``)."""


def _client(engine: Engine, quiet: bool) -> tuple[Any, Any]:
    """A connected ``distributed.Client`` and the local cluster it owns (None for ``--cluster``)."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    dask.config.set({"distributed.scheduler.allowed-failures": RETRIES + 1})
    if engine.cluster is None:
        env = {k: os.environ.get(k, "1") for k in WORKER_THREAD_VARIABLES}
        # the workers ignore Ctrl-C (a terminal sends it to every process of the group): this
        # process alone handles it, cancels the run's tasks and stops them
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            cluster = LocalCluster(  # type: ignore[no-untyped-call]  # distributed's LocalCluster is unannotated
                n_workers=engine.jobs, threads_per_worker=1, processes=True, dashboard_address=None, env=env,
                host="127.0.0.1", silence_logs=logging.ERROR)
        except Exception as exc:  # any failure to start the cluster is one line
            raise ClusterError(f"cannot start a local cluster of {engine.jobs} workers ({exc})") from None
        finally:
            signal.signal(signal.SIGINT, previous)
        return Client(cluster), cluster  # type: ignore[no-untyped-call]  # distributed's Client is unannotated
    target = engine.cluster
    is_address = "://" in target
    if not is_address and not os.path.isfile(target):
        raise ClusterError(f"{target}: --cluster is neither an address (tcp://HOST:PORT) nor a scheduler file")
    try:
        if is_address:
            client = Client(target, timeout=engine.timeout_s)  # type: ignore[no-untyped-call]  # unannotated
        else:
            client = Client(scheduler_file=target, timeout=engine.timeout_s)  # type: ignore[no-untyped-call]  # same
    except Exception as exc:  # OSError, TimeoutError, a malformed address or file: one line
        raise ClusterError(f"cannot reach the Dask scheduler at {target} within {engine.timeout_s:g} s "
                           f"({type(exc).__name__}: {exc})".rstrip(" ()")) from None
    if not quiet:
        try:
            link = client.dashboard_link
        except Exception:  # the scheduler runs no dashboard (it needs bokeh): nothing to show
            link = None
        if link:
            sys.stderr.write(f"dask dashboard: {link}\n")
    return client, None


class Pool:
    """An :class:`Engine` opened for several runs of tasks (one cluster started or reached once).

    Use as a context manager; :meth:`run` is :func:`run_tasks` on it.
    """

    def __init__(self, engine: Engine, quiet: bool = True) -> None:
        self.engine = engine
        self.quiet = quiet
        self._client: Any = None
        self._cluster: Any = None
        self._kept: dict[str, str | None] = {}
        self._children: set[int | None] = set()

    def __enter__(self) -> Pool:
        if self.engine.distributed:
            self._kept = {k: os.environ.get(k) for k in (*WORKER_THREAD_VARIABLES, "MALLOC_TRIM_THRESHOLD_")}
            import multiprocessing
            self._children = {c.pid for c in multiprocessing.active_children()}
            try:
                self._client, self._cluster = _client(self.engine, self.quiet)
            except BaseException:
                self._restore()
                raise
        return self

    def __exit__(self, *exc: object) -> None:
        for thing in (self._client, self._cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # shutting down a cluster that lost its workers may raise; the run is over
                    pass
        self._client = self._cluster = None
        self._stop_workers()
        self._restore()

    def _stop_workers(self) -> None:
        """The local cluster's worker processes (children of this process) that its ``close`` left
        running, e.g. when Ctrl-C cut it short: terminated, then killed; none outlives the run."""
        import multiprocessing
        left = [c for c in multiprocessing.active_children() if c.pid not in self._children]
        for c in left:
            c.terminate()
        for c in left:
            c.join(10)
            if c.is_alive():
                c.kill()
                c.join(5)

    def _restore(self) -> None:
        """distributed sets its workers' thread variables in this process's environment too: undo it."""
        for k, v in self._kept.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        self._kept = {}

    def run(self, fn: Callable[..., R], tasks: Sequence[tuple[Any, ...]],
            on_done: Callable[[int, R], None] | None = None, name: str = "task") -> list[R]:
        """See :func:`run_tasks`."""
        results: list[Any] = [None] * len(tasks)
        if self._client is None:
            for i, t in enumerate(tasks):
                results[i] = fn(*t)
                if on_done is not None:
                    on_done(i, results[i])
            return results
        from distributed import as_completed

        run_id = os.urandom(4).hex()
        futures: list[Any] = []
        try:
            futures = [self._client.submit(fn, *t, key=f"{name}-{i}-{run_id}", pure=False, retries=RETRIES)
                       for i, t in enumerate(tasks)]
            index = {f.key: i for i, f in enumerate(futures)}
            for f in as_completed(futures):  # type: ignore[no-untyped-call]  # unannotated in distributed
                i = index[f.key]
                try:
                    results[i] = f.result()
                except Exception as exc:
                    raise ClusterError(f"{name} {i} failed on the cluster ({type(exc).__name__}: {exc})") from None
                if on_done is not None:
                    on_done(i, results[i])
        except BaseException:
            if futures:
                try:
                    self._client.cancel(futures, force=True)
                except Exception:  # the cluster may already be gone; nothing more to cancel
                    pass
            raise
        return results


def run_tasks(fn: Callable[..., R], tasks: Sequence[tuple[Any, ...]], engine: Engine | Pool,
              on_done: Callable[[int, R], None] | None = None, name: str = "task", quiet: bool = True) -> list[R]:
    """``[fn(*t) for t in tasks]``, run where ``engine`` says.

    Parameters
    ----------
    fn : a module-level function (pickled to the workers); a task's own failure should be part of
        its result (an exception raised by ``fn`` after the retries ends the whole run).
    tasks : the arguments of each call.
    engine : where to run them: an :class:`Engine` (opened and closed for this run) or an open :class:`Pool`.
    on_done : called in this process as each task completes, with its index and result.
    name : prefix of the Dask task keys (``name-<index>``), shown on the dashboard.
    quiet : no dashboard line.

    Returns
    -------
    The results, in the order of ``tasks``.
    """
    if isinstance(engine, Pool):
        return engine.run(fn, tasks, on_done, name)
    if engine.distributed and not tasks:
        return []
    with Pool(engine, quiet) as pool:
        return pool.run(fn, tasks, on_done, name)
