"""Where the jobs run: a local thread pool or a Dask cluster.

Either way each thread that runs jobs maps them on its own warm worker
process (:mod:`.warm`); the workers are stopped when the batch ends.
"""
from __future__ import annotations

import time

from ...errors import BatchError
from .files import one_line
from .jobs import kill_live_workers, run_job
from .warm import stop_idle_workers


def run_local(specs, jobs_n, on_done, tick):
    import concurrent.futures as cf

    pool = cf.ThreadPoolExecutor(max_workers=jobs_n, thread_name_prefix="arap-batch")
    try:
        pending = {pool.submit(run_job, s): s for s in specs}
        while pending:
            done, _ = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                on_done(pending.pop(fut), fut.result())
            tick()
    except BaseException:
        kill_live_workers()
        pool.shutdown(wait=False, cancel_futures=True)
        kill_live_workers()
        raise
    pool.shutdown(wait=True)
    kill_live_workers()


def run_dask(specs, address, local_n, on_done, tick, log):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise BatchError("--dask/--dask-local need dask.distributed: pip install '.[dask]' "
                         "(or pip install 'dask[distributed]')") from None
    cluster = None
    if local_n:
        # Threads are enough inside the cluster: each task only waits on its own child process.
        cluster = LocalCluster(n_workers=local_n, threads_per_worker=1, processes=False,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"cannot reach the dask scheduler at {address}: {exc}") from None
    log(f"dask: {client}")
    try:
        futures = {}
        for s in specs:
            fut = client.submit(run_job, s, key=f"arap-sphere-{s['rel']}-{time.time_ns()}",
                                pure=False, retries=0)
            futures[fut.key] = (fut, s)
        for fut in as_completed([f for f, _ in futures.values()]):
            spec = futures[fut.key][1]
            try:
                result = fut.result()
            except Exception as exc:  # the task itself died (worker lost...): fail only that input
                result = {"status": "failed", "report": None, "seconds": None,
                          "reason": f"dask task failed: {type(exc).__name__}: {one_line(exc)}"}
            on_done(spec, result)
            tick()
    finally:
        if cluster is None:
            try:        # this batch's warm workers there (not those another batch is using)
                client.run(stop_idle_workers)
            except Exception as exc:  # noqa: BLE001 - a scheduler gone by now takes its workers with it
                log(f"dask: could not stop the warm workers: {type(exc).__name__}: {one_line(exc)}")
        client.close()
        if cluster is not None:
            cluster.close()
        kill_live_workers()
