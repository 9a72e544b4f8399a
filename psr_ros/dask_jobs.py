"""Offline jobs (campaign and sensitivity fits) on a Dask distributed cluster.

``dask_job_map(address)`` connects to a running scheduler and yields a
``psr_ros.core.derivatives.campaigns.JobMap`` that submits every job to the cluster's workers.
The workers need psr_ros importable (the same version), since the job functions are sent by name.
``distributed`` is imported only here, so the commands that do not use a cluster do not pay
for its import.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING

from psr_ros.errors import InputError

if TYPE_CHECKING:
    from psr_ros.core.derivatives.campaigns import Job, JobMap, JobResult

__all__ = ['CONNECT_TIMEOUT', 'SchedulerError', 'dask_job_map']

CONNECT_TIMEOUT = 10.0
"""Seconds to wait for the scheduler before giving up."""


class SchedulerError(InputError):
    """The Dask scheduler cannot be reached; the message names the address and the fix."""


@contextmanager
def dask_job_map(address: str, timeout: float | None = None) -> Iterator[JobMap]:
    """Connect to a Dask scheduler and yield a JobMap running on its workers.

    Args:
        address: Scheduler address, e.g. ``tcp://10.0.0.5:8786`` (or a ``LocalCluster``'s
            ``scheduler_address``).
        timeout: Seconds to wait for the connection (default ``CONNECT_TIMEOUT``).

    Yields:
        ``map_jobs(fn, jobs)``: submits every job at once and yields the results in job order
        as they arrive.

    Raises:
        SchedulerError: No scheduler answers at ``address``.
    """
    from distributed import Client

    try:
        client = Client(address, timeout=CONNECT_TIMEOUT if timeout is None else timeout,
                        set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise SchedulerError(
            f'--scheduler {address}: no Dask scheduler answered ({err}); start one '
            f'(`dask scheduler`, plus `dask worker ADDRESS` on each machine) and give its '
            f'address, e.g. tcp://HOST:8786, or leave --scheduler out to use local '
            f'processes') from err

    def run(fn: Callable[[Job], JobResult], jobs: Sequence[Job]) -> Iterator[JobResult]:
        # pure=False: two identical jobs are still two fits (the results must be per job).
        futures = client.map(fn, list(jobs), pure=False)
        try:
            for future in futures:
                yield future.result()
        finally:
            client.cancel(futures)

    with client:
        yield run
