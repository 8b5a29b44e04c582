"""Episode-parallel back-ends: jobs run by workers that build their state once; results stream back.

One small interface for every job that runs many independent episodes (the comparison, learned
evaluation, demonstration collection):

* a :class:`WorkerSetup` says how a worker builds its state once (a world, a loaded policy);
  the object it builds has ``run(job) -> result``;
* :func:`open_session` connects to the chosen back-end (:class:`BackendConfig`); its
  :meth:`Session.backend` gives a :class:`Backend` that takes jobs (:meth:`Backend.submit`) and
  hands back each finished one in completion order (:meth:`Backend.next_done`, a :class:`Done`).

Three implementations: in the calling process (one process-pool worker), a spawn process pool
(:class:`ProcessBackend`) and Ray actors (:mod:`robot.parallel_ray`, one actor per worker, imported
only when ``kind="ray"``: Ray itself is never imported otherwise). The driver alone writes files;
workers return what they made. A job whose worker dies (a segfault, a killed process, a lost
node) runs again, at most ``retries`` times, and comes back once: as its result or as a
:class:`Done` with ``lost=True``. Which job killed a process-pool worker is unknown, so there
every job running at that moment is charged a try; a Ray actor runs one job at a time, so only
its own job is.
"""

from __future__ import annotations

import argparse
import errno
import logging
import multiprocessing as mp
import os
import re
import traceback
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

from robot.validate import check_fields

log = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("process", "ray")
DEFAULT_RETRIES = 1  # a job whose worker died runs once more, then comes back lost
_ADDRESS = re.compile(r"^(?:ray://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})$")


class BackendUnavailable(ValueError):
    """The chosen back-end cannot be used (Ray not installed, no cluster at the address)."""


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


class DiskFull(OSError):
    """A worker's disk is full: every later job would fail alike, so the run stops (finished work is kept)."""


class WorkerSetupError(RuntimeError):
    """A worker could not build its state (a policy that does not load): the run cannot go on."""


@dataclass(frozen=True)
class BackendConfig:
    """Which back-end runs the jobs and how many workers it keeps."""

    kind: str = "process"  # process | ray
    workers: int = 1
    address: str | None = None  # ray: "auto" or HOST:PORT (ray://HOST:PORT for Ray Client); None starts one
    retries: int = DEFAULT_RETRIES  # runs more of a job whose worker died
    cpus_per_worker: int = 1  # ray: the CPUs each actor reserves (its episodes run single-threaded)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in BACKENDS:
            raise ValueError(f"unknown backend {self.kind!r}; choose from {', '.join(BACKENDS)}")
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers}")
        if self.retries < 0:
            raise ValueError(f"retries must be non-negative, got {self.retries}")
        if self.cpus_per_worker < 1:
            raise ValueError(f"cpus_per_worker must be at least 1, got {self.cpus_per_worker}")
        if self.address is not None:
            if self.kind != "ray":
                raise ValueError("--ray-address needs --backend ray")
            parse_address(self.address)


def parse_address(address: str) -> tuple[str, int] | None:
    """(host, port) of a ``HOST:PORT`` Ray address, None for ``auto``; ``ValueError`` otherwise."""
    if address == "auto":
        return None
    m = _ADDRESS.match(address.strip())
    if not m or not 0 < int(m.group("port")) < 65536:
        raise ValueError(f"--ray-address must be 'auto' or HOST:PORT (e.g. 10.0.0.5:6379), got {address!r}")
    return m.group("host").strip("[]"), int(m.group("port"))


class Worker(Protocol):
    """What a :class:`WorkerSetup` builds: one worker's state, running one job at a time."""

    def run(self, job: Any) -> Any: ...


@dataclass(frozen=True)
class WorkerSetup:
    """How a worker builds its state, once per process or actor: ``factory(*args)`` (both picklable)."""

    factory: Callable[..., Worker]
    args: tuple[Any, ...] = ()

    def build(self) -> Worker:
        return self.factory(*self.args)


@dataclass(frozen=True)
class Done:
    """A finished job: its ``result``, or ``error`` (the job raised, or its worker died ``attempts`` times:
    then ``lost``)."""

    key: Hashable
    result: Any = None
    error: str | None = None
    lost: bool = False
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class _Job:
    key: Hashable
    job: Any
    attempts: int = 0


class WorkerState:
    """A worker's built state, or why it could not be built (reported to the driver with each job)."""

    def __init__(self, setup: WorkerSetup) -> None:
        self.worker: Worker | None = None
        self.setup_error: str | None = None
        try:
            self.worker = setup.build()
        except Exception as exc:  # noqa: BLE001 - the driver says it, once, and stops
            log.exception("worker setup failed")
            self.setup_error = f"{type(exc).__name__}: {exc}"

    def call(self, job: Any) -> tuple[str, Any]:
        """("ok", result), ("error", text) when the job raised, ("setup", text) when the worker has no state."""
        if self.worker is None:
            return "setup", self.setup_error
        try:
            return "ok", self.worker.run(job)
        except OSError as exc:
            if exc.errno in DISK_FULL_ERRNOS:  # not this job's fault: the driver stops the run with one line
                return "disk", f"{exc.strerror or exc} ({exc.filename or 'a worker file'})"
            log.exception("job failed")
            return "error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}"
        except Exception as exc:  # noqa: BLE001 - one job's failure is its own
            log.exception("job failed")
            return "error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}"


def settle(item: _Job, status: str, value: Any) -> Done:
    """The :class:`Done` of a job whose worker answered ``(status, value)`` (see :meth:`WorkerState.call`)."""
    if status == "setup":
        raise WorkerSetupError(f"a worker could not start: {value}")
    if status == "disk":
        raise DiskFull(errno.ENOSPC, f"a worker's disk is full: {value}")
    if status == "error":
        return Done(item.key, error=str(value), attempts=item.attempts)
    return Done(item.key, result=value, attempts=item.attempts)


class Backend(ABC):
    """Runs jobs on its workers; hands each finished one back once, in completion order."""

    workers: int

    def __init__(self, setup: WorkerSetup, workers: int, retries: int = DEFAULT_RETRIES) -> None:
        self.setup, self.workers, self.retries = setup, workers, retries
        self._queue: deque[_Job] = deque()

    def submit(self, key: Hashable, job: Any) -> None:
        """Queue ``job`` (started as soon as a worker is free); ``key`` names it in its :class:`Done`."""
        self._queue.append(_Job(key, job))

    @property
    @abstractmethod
    def pending(self) -> int:
        """Jobs submitted and not yet handed back."""

    @abstractmethod
    def next_done(self) -> Done:
        """Block until a job finishes and return it; ``RuntimeError`` when nothing is pending."""

    def free_slots(self) -> int:
        """How many more jobs would start at once (a driver that plans jobs as results land fills these)."""
        return max(0, self.workers - self.pending)

    def map_unordered(self, jobs: Iterable[tuple[Hashable, Any]]) -> Iterator[Done]:
        """Submit every ``(key, job)`` and yield each as it finishes."""
        for key, job in jobs:
            self.submit(key, job)
        while self.pending:
            yield self.next_done()

    def _lost(self, item: _Job, why: str) -> Done | None:
        """A job whose worker died: queued again (first in line) while it has tries left, else lost."""
        if item.attempts <= self.retries:
            log.warning("a worker died running %s (%s); running it again", item.key, why)
            self._queue.appendleft(item)
            return None
        log.error("a worker died running %s %d time(s) (%s): given up", item.key, item.attempts, why)
        return Done(item.key, error=f"worker died ({why}), {item.attempts} tries", lost=True, attempts=item.attempts)

    def close(self) -> None:
        """Stop the workers (jobs still pending are dropped)."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InlineBackend(Backend):
    """One worker in the calling process (the process pool's ``workers=1``): no pickling, no start-up."""

    def __init__(self, setup: WorkerSetup, retries: int = DEFAULT_RETRIES) -> None:
        super().__init__(setup, 1, retries)
        self._state: WorkerState | None = None

    @property
    def pending(self) -> int:
        return len(self._queue)

    def next_done(self) -> Done:
        if not self._queue:
            raise RuntimeError("no job pending")
        if self._state is None:
            self._state = WorkerState(self.setup)
        item = self._queue.popleft()
        item.attempts += 1
        return settle(item, *self._state.call(item.job))


_PROCESS_STATE: list[WorkerState] = []  # the one worker state of a pool process (set by its initializer)


def _start_process(setup: WorkerSetup) -> None:
    _PROCESS_STATE[:] = [WorkerState(setup)]


def _call_in_process(job: Any) -> tuple[str, Any]:
    return _PROCESS_STATE[0].call(job)


class ProcessBackend(Backend):
    """A spawn process pool; each process builds its worker state once (the pool's initializer).

    At most ``workers`` jobs are handed to the pool at a time, so a dead process charges a try only
    to the jobs that were running; the pool is then rebuilt.
    """

    def __init__(self, setup: WorkerSetup, workers: int, retries: int = DEFAULT_RETRIES) -> None:
        super().__init__(setup, workers, retries)
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict[Future, _Job] = {}
        self._ready: deque[Done] = deque()  # finished or lost jobs of a broken pool, handed back one per call

    @property
    def pending(self) -> int:
        return len(self._queue) + len(self._running) + len(self._ready)

    def _fill(self) -> None:
        while self._queue and len(self._running) < self.workers:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                                 initializer=_start_process, initargs=(self.setup,))
            item = self._queue.popleft()
            item.attempts += 1
            self._running[self._pool.submit(_call_in_process, item.job)] = item

    def next_done(self) -> Done:
        while True:
            if self._ready:
                return self._ready.popleft()
            self._fill()
            if not self._running:
                raise RuntimeError("no job pending")
            finished, _ = wait(list(self._running), return_when=FIRST_COMPLETED)
            for fut in finished:
                item = self._running.pop(fut)
                try:
                    status, value = fut.result()
                except BrokenProcessPool:
                    self._broken(item)
                    break
                except Exception as exc:  # noqa: BLE001 - e.g. a result that did not unpickle
                    return Done(item.key, error=f"{type(exc).__name__}: {exc}", attempts=item.attempts)
                return settle(item, status, value)

    def _broken(self, item: _Job) -> None:
        """A pool process died: jobs that finished before keep their results; the others running are
        charged a try (queued again or given up) and the pool is rebuilt on the next start."""
        charged = [item]
        for fut, other in list(self._running.items()):
            del self._running[fut]
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                self._ready.append(settle(other, *fut.result()))
            else:
                charged.append(other)
        self._restart()
        self._ready.extend(d for d in (self._lost(c, "a worker process died") for c in charged) if d is not None)

    def _restart(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None
        self._running.clear()
        self._queue.clear()
        self._ready.clear()


class Session(ABC):
    """A connection to a back-end: how many CPUs it offers and the workers it will run."""

    def __init__(self, config: BackendConfig) -> None:
        self.config = config

    @property
    @abstractmethod
    def cpus(self) -> int:
        """CPUs the back-end offers (this machine's, or the Ray cluster's)."""

    @property
    def workers(self) -> int:
        """The workers a :meth:`backend` keeps (the config's, at most what the back-end can run at once)."""
        return self.config.workers

    @abstractmethod
    def backend(self, setup: WorkerSetup) -> Backend:
        """A back-end whose workers build their state with ``setup``."""

    def close(self) -> None:
        """Disconnect (a local Ray instance this session started stops)."""

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ProcessSession(Session):
    """This machine's processes: one worker runs in the calling process, more in a spawn pool."""

    @property
    def cpus(self) -> int:
        return os.cpu_count() or 1

    def backend(self, setup: WorkerSetup) -> Backend:
        if self.config.workers == 1:
            return InlineBackend(setup, self.config.retries)
        return ProcessBackend(setup, self.config.workers, self.config.retries)


def open_session(config: BackendConfig) -> Session:
    """Connect to the back-end of ``config`` before any work: for Ray, import it, reach the cluster
    (or start a local instance) and warn when ``workers`` exceeds its CPUs. Every problem is a
    one-line :class:`BackendUnavailable` (a ``ValueError``)."""
    if config.kind == "process":
        return ProcessSession(config)
    from robot.parallel_ray import RaySession  # Ray is imported here only

    return RaySession(config)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend process|ray`` and ``--ray-address`` on a command line."""
    parser.add_argument("--backend", choices=BACKENDS, default="process",
                        help="where episodes run: 'process' (this machine's worker processes, the default) or "
                             "'ray' (Ray actors, one per worker; pip install -e '.[scale]'; docs/scale-out.md)")
    parser.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                        help="with --backend ray: the cluster to join ('auto': the one started on this machine by "
                             "'ray start'); default: a local Ray instance that starts and stops with the command")


def backend_config(args: argparse.Namespace, workers: int) -> BackendConfig:
    """The :class:`BackendConfig` of parsed :func:`add_backend_arguments` options."""
    return BackendConfig(kind=args.backend, workers=workers, address=args.ray_address)
