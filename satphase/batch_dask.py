"""Fleet replay on Dask distributed: a :data:`satphase.batch.Executor` over a cluster.

With no scheduler address a ``LocalCluster`` of ``workers`` processes (default: the number
of cores) with one thread each runs here and is closed at the end; with one, the jobs go to
that cluster (its workers must import the same satphase and see the same paths). One task
per bag (:func:`satphase.batch.run_job`): a worker holds one bag's replay at a time, so its
memory is bounded by one replay, and sends back a small record. A worker that dies in a
task has that task rescheduled on another by the scheduler (up to
``distributed.scheduler.allowed-failures`` times, then the bag fails with ``KilledWorker``).

Imported only by ``satphase batch``: nothing else pays for dask.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import dask
from distributed import Client, KilledWorker, LocalCluster, as_completed

from satphase.batch import BagJob, BagRecord, code_fingerprint, failed_record, run_job
from satphase.errors import SatphaseError, UsageError

__all__ = ['DaskExecutor']

#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT_S = 20.0
#: Settings of the local workers: no statistical profiler (it walks the task thread's stack
#: every 10 ms, taking the GIL from the replay: 16 to 30 % per bag measured on 2 cores), a
#: slower event-loop tick (20 ms by default), and worker processes forked from this one,
#: which has imported satphase already (0.1 s to start against 1.3 s or more for a fresh
#: interpreter importing distributed, numpy and scipy: as long as two cores take to replay
#: several bags). Workers of an existing cluster take the first two from their own
#: environment (the README's commands set them).
LOCAL_WORKER_CONFIG: dict[str, Any] = {
    'distributed.worker.profile.enabled': False,
    'distributed.admin.tick.interval': '1s',
    'distributed.admin.system-monitor.gil.enabled': False,
    'distributed.worker.multiprocessing-method': 'fork',
}


def _cores() -> int:
    """The cores this process may run on (its affinity: a container's or taskset's)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:      # not on Linux
        return os.cpu_count() or 1


def _worker_code() -> str:
    """Runs on each worker: the fingerprint of the satphase code it imports."""
    return code_fingerprint()


class DaskExecutor:
    """Run batch jobs on a Dask cluster: ``DaskExecutor(workers=N)`` or
    ``DaskExecutor(scheduler='tcp://host:8786')``; call it with ``(jobs, on_record)``."""

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None) -> None:
        if workers is not None and workers < 1:
            raise UsageError(f'--workers must be at least 1, got {workers}')
        if workers is not None and scheduler is not None:
            raise UsageError('--workers and --scheduler exclude each other: an existing '
                             "cluster's workers are started with it")
        self.workers = workers or _cores()
        self.scheduler = scheduler

    def _local_cluster(self) -> LocalCluster:
        """Processes, one thread each: the replay holds the GIL, and a process per core
        bounds each worker's memory to the bag it replays.

        The workers are forked with SIGINT ignored (an ignored signal survives fork and
        exec): a terminal's Ctrl-C, sent to the whole process group, then reaches this
        process alone, which closes the cluster; a worker never dies of it half started,
        with a traceback. (This process ignores it too while the cluster starts.)
        """
        in_main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main_thread else None
        try:
            # No dashboard; the scheduler's HTTP server on any free local port (its default,
            # 8787, may be another cluster's: a warning on stderr).
            with dask.config.set(LOCAL_WORKER_CONFIG):   # the nannies pass it on
                return LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                    processes=True, dashboard_address=None,
                                    silence_logs=logging.CRITICAL,
                                    scheduler_kwargs={'dashboard': False,
                                                      'dashboard_address': '127.0.0.1:0'})
        finally:
            if in_main_thread:
                signal.signal(signal.SIGINT, previous)

    @contextmanager
    def _client(self) -> Iterator[Client]:
        if self.scheduler is None:
            with self._local_cluster() as cluster:
                with Client(cluster) as client:
                    yield client
            return
        try:
            client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
        except ValueError as err:
            raise UsageError(f'--scheduler {self.scheduler}: {err}') from err
        except (OSError, TimeoutError) as err:
            raise SatphaseError(f'cannot reach the Dask scheduler at {self.scheduler}: '
                                f'{err}') from err
        with client:
            self._check_workers(client)
            yield client

    @staticmethod
    def _check_workers(client: Client) -> None:
        """Refuse workers running other satphase code: their outputs would differ."""
        try:
            codes: dict[str, Any] = client.run(_worker_code)
        except Exception as err:     # an import error on a worker, reported as is
            raise SatphaseError(f'the Dask workers cannot run satphase: '
                                f'{type(err).__name__}: {err}') from err
        mine = code_fingerprint()
        other = sorted(w for w, code in codes.items() if code != mine)
        if other:
            raise SatphaseError(f'Dask worker(s) {", ".join(other)} run other satphase code '
                                'than this one; install the same version on every worker')

    def __call__(self, jobs: Sequence[BagJob], on_record: Callable[[BagRecord], None]
                 ) -> None:
        with self._client() as client:
            job_of = {}
            futures = []
            for index, job in enumerate(jobs):
                future = client.submit(run_job, job, key=f'satphase-replay-{index}',
                                       pure=False)
                job_of[future.key] = job
                futures.append(future)
            try:
                for future in as_completed(futures):
                    job = job_of[future.key]
                    try:
                        record = future.result()
                    except KilledWorker as err:
                        record = failed_record(
                            job, 'every worker that ran it died (killed, or out of memory): '
                                 f'{err}')
                    except Exception as err:    # e.g. a worker that cannot import it
                        record = failed_record(job, f'{type(err).__name__}: {err}')
                    on_record(record)
            except BaseException:
                client.cancel(futures)
                raise
