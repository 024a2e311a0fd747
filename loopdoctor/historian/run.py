"""Running an assessment plan: serially, on a local Dask cluster, or on an existing one.

Each task holds many loops (one task per loop would drown the scheduler in
overhead) and, for a Parquet file, only the row ranges it reads itself: the
scheduler carries the plan and the results, never the samples.  The local
cluster has single-threaded worker processes (the assessment holds the GIL in
numpy between calls), warmed up by importing the assessment before the first
task.  The results are ranked the same way whatever ran them, so a cluster run
gives exactly the serial run's document.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from loopdoctor.errors import UsageError
from loopdoctor.historian.sources import AssessTask, Plan
from loopdoctor.monitor.assessment import LoopAssessment, rank

__all__ = ["Progress", "local_cluster", "run_assessment", "warm_up"]

#: Called with (loops done, loops in all) after each task.
Progress = Callable[[int, int], None]


def _run_task(task: AssessTask) -> list[LoopAssessment]:
    return task.run()


def warm_up() -> None:
    """Pay a worker's first-call costs before its first task: the imports (numpy,
    scipy.fft, pyarrow) and one small assessment (FFT plans, first calls)."""
    import numpy as np

    from loopdoctor.monitor.assessment import assess_loop

    t = np.arange(1200.0)
    op = 50.0 + np.sin(2 * np.pi * t / 60.0)
    assess_loop("warm-up", t, op, 20.0 - 0.5 * np.sin(2 * np.pi * t / 60.0), np.full(t.size, 20.0))


#: The environment of the worker processes: one BLAS thread each, and glibc's own
#: malloc tuning.  (distributed's default also sets MALLOC_TRIM_THRESHOLD_=65536,
#: which turns glibc's dynamic mmap threshold off: every FFT-sized array is then
#: mapped and faulted in anew, measured 15–30 % more CPU per loop.)
WORKER_ENVIRONMENT: dict[str, int] = {
    "OMP_NUM_THREADS": 1,
    "MKL_NUM_THREADS": 1,
    "OPENBLAS_NUM_THREADS": 1,
}


def local_cluster(workers: int) -> Any:
    """A local Dask cluster for the assessment: ``workers`` processes of one thread,
    no dashboard, :data:`WORKER_ENVIRONMENT`, and the workers' statistical
    profiler off (a thread sampling the task's stack every 10 ms costs the task CPU)."""
    import dask
    from distributed import LocalCluster

    settings = {
        "distributed.worker.profile.enabled": False,
        "distributed.nanny.pre-spawn-environ": dict(WORKER_ENVIRONMENT),
    }
    with dask.config.set(settings):
        return LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )


def run_assessment(
    plan: Plan,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Progress | None = None,
) -> list[LoopAssessment]:
    """Assess every loop of ``plan``; ranked by priority.

    Parameters
    ----------
    plan
        From :func:`loopdoctor.historian.plan_tasks` or ``plan_sessions``.
    workers
        Start a local Dask cluster of this many single-threaded worker
        processes for the run (closed afterwards).
    scheduler
        Address of an existing Dask scheduler, ``tcp://HOST:PORT``.
    progress
        Told after each task how many loops are done.

    Neither ``workers`` nor ``scheduler``: serial, in this process.
    """
    if workers is not None and scheduler is not None:
        raise UsageError("--workers and --scheduler: give one of them, not both")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers = {workers!r}: must be >= 1")
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise UsageError(f"--scheduler = {scheduler!r}: must be an address like tcp://HOST:PORT")
    results: list[LoopAssessment] = []
    total = plan.loops
    if workers is None and scheduler is None:
        for task in plan.tasks:
            results.extend(task.run())
            if progress is not None:
                progress(len(results), total)
        return rank(results)
    from distributed import Client, as_completed

    cluster = None
    if workers is not None:
        cluster = local_cluster(workers)
        client = Client(cluster)  # type: ignore[no-untyped-call]
    else:
        try:
            client = Client(scheduler, timeout="10s")  # type: ignore[no-untyped-call]
        except OSError as exc:
            raise UsageError(f"--scheduler = {scheduler!r}: cannot connect ({exc})") from None
    try:
        client.run(warm_up)
        futures = client.map(_run_task, list(plan.tasks), pure=False)
        for future in as_completed(futures):  # type: ignore[no-untyped-call]
            results.extend(future.result())
            if progress is not None:
                progress(len(results), total)
    finally:
        client.close()  # type: ignore[no-untyped-call]
        if cluster is not None:
            cluster.close()
    return rank(results)
