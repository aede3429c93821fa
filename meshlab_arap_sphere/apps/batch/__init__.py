"""Batches of mesh files: scan and plan, the OUTDIR lock, one worker process per mesh,
the summary, local and Dask executors, and the orchestration (``run_batch``)."""
