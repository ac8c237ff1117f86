"""Where a study's points run: worker processes, threads, this process, or a dask cluster.

:func:`execute` is the one entry point (``spa-mj sweep``, the tuner and the
margin search run their points through it). A job is ``(index, point,
scenario, folder, plots)``; :func:`execute` yields one summary row per job as
it finishes, in any order, and every job's ``folder`` is, afterwards, a
complete results folder or absent (docs/studies.md#executors):

``process``
    Each point in a worker process (``workers`` of them; with one worker
    still a child process, never this one). The worker writes the point's
    folder. A worker closes its inherited copy of the study's claim and
    exits when this process dies (:mod:`spa_mj.infra.claim`), so a
    ``kill -9`` of this process alone leaves the study free to resume.
``threads``
    MuJoCo points on ``workers`` threads of this process
    (:func:`spa_mj.engines.mujoco.batch.iter_batch`, native callbacks, each
    point bit-identical to the point run alone); analytic points in worker
    processes first; ``sim.step_check`` points one at a time. This process
    writes every folder.
``batch``
    As ``threads``, but the MuJoCo points are stepped together by
    ``mujoco.batch.Batch`` on ``workers`` C++ threads (the same record loop
    and the same bits; slower than ``threads`` on the measured machine:
    docs/engines.md).
``serial``
    One point after the other in this process.
``dask``
    Each point a task on a ``dask.distributed`` cluster: the one at
    ``scheduler`` (``tcp://HOST:PORT``), or a local one of ``workers`` worker
    processes with one thread each. The worker runs the point and writes its
    results folder into a private temporary folder (named with the worker's
    pid and start time: one left by a killed worker is removed by the next
    point on that machine), returns the folder's files (a few MB for a 20 s
    run) and removes it; **this process (the
    client) writes every point's folder**, so no filesystem is shared with
    the workers. A worker that dies mid-point has its task re-run by the
    scheduler on another worker (up to ``distributed.scheduler.allowed-failures``
    times, 3 by default); beyond that the point is recorded as failed.

MuJoCo's callbacks are global to a process: no two MuJoCo runs share one
process at once on any executor (a dask task holds :data:`_RUN_LOCK` for its
run, so even a worker started with several threads runs one point at a time).

Every point runs with the BLAS/LAPACK libraries limited to one thread
(:func:`one_blas_thread`): OpenBLAS splits its work differently for another
thread count, and the analytic engine's implicit solver (LU factorisations)
then differs in the last bits; one thread is the only count that is the same
on every executor and every machine (a dask worker's nanny sets one thread
too). So the same scenario gives bit-identical metrics on all four executors.
"""

from __future__ import annotations

import os
import re
import secrets
import threading
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path, PurePosixPath

from spa_mj.infra.errors import ScenarioError
from spa_mj.infra.folders import atomic_folder
from spa_mj.infra.blas import one_blas_thread
from spa_mj.run.outputs import COLUMNS, OPTIONAL_COLUMNS

__all__ = ["EXECUTORS", "METRIC_COLUMNS", "OPTIONAL_COLUMNS", "ExecutorError", "execute", "open_dask",
           "check_scheduler", "one_blas_thread"]

EXECUTORS = ("process", "threads", "batch", "serial", "dask")
METRIC_COLUMNS = tuple(n for n in COLUMNS if n != "status")
"""The metrics.json entries every summary row of a run point carries (beside ``status``;
:data:`spa_mj.run.outputs.COLUMNS`)."""

_RUN_LOCK = threading.Lock()
"""Held by a dask task around its run: one run at a time per worker process."""

_SCHEDULER = re.compile(r"^(tcp|tls)://[A-Za-z0-9._\-\[\]:]+:[0-9]{1,5}$")
DASK_CONNECT_TIMEOUT = "10s"
"""How long the client waits for an existing scheduler before refusing (exit 2)."""


class ExecutorError(ScenarioError):
    """The executor cannot be used as asked (no scheduler at the address, ...): exit 2."""


def check_scheduler(address) -> str:
    """``address`` if it reads ``tcp://HOST:PORT`` (or ``tls://``), else :class:`ExecutorError`."""
    text = str(address)
    if len(text) > 300 or not _SCHEDULER.match(text):
        shown = text if len(text) <= 80 else text[:77] + "..."
        raise ExecutorError(f"--scheduler must be an address tcp://HOST:PORT, got {shown!r}")
    port = int(text.rsplit(":", 1)[1])
    if not 0 < port < 65536:
        raise ExecutorError(f"--scheduler port must be 1..65535, got {port}")
    return text


# ------------------------------------------------------------------ rows


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


def _row(job, doc: dict | None = None, error: str | None = None) -> dict:
    index, point, _scenario, folder, _plots = job
    row = {"index": index, **point, "folder": f"runs/{Path(folder).name}"}
    if doc is None:
        row.update(status="failed", error=error or "unknown error")
        return row
    row.update(status=doc["status"], **{k: doc[k] for k in METRIC_COLUMNS},
               **{k: doc[k] for k in OPTIONAL_COLUMNS if k in doc})
    return row


def _run_into(scenario, folder: Path, plots: bool) -> dict:
    """Run ``scenario`` through the pipeline and write its results INTO ``folder``; its metrics."""
    from spa_mj.run.pipeline import run_into

    with one_blas_thread():
        return run_into(scenario, folder, plots=plots).metrics


def _run_one(job) -> dict:
    """Run one point into its folder (in this or a worker process). Returns its summary row."""
    _index, _point, scenario, folder, plots = job
    try:
        with atomic_folder(folder, "run") as tmp:
            doc = _run_into(scenario, tmp, plots)
    except Exception as exc:  # one bad point must not abort the study
        return _row(job, error=_error_text(exc))
    return _row(job, doc)


# -------------------------------------------------------------- execute


def execute(jobs, workers: int = 1, executor: str = "process", scheduler: str | None = None):
    """Run ``jobs`` and yield one summary row per job as it finishes (any order).

    Parameters
    ----------
    jobs : iterable of tuple
        ``(index, point, scenario, folder, plots)``: the row's index, the
        point's ``{dotted key: value}``, its resolved scenario, its results
        folder (``runs/<id>``) and whether to write its figures.
    workers : int
        Worker processes (``process``, local ``dask``), threads (``threads``).
    executor : {"process", "threads", "batch", "serial", "dask"}
        See the module docstring.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running dask scheduler (``dask`` only).

    Yields
    ------
    dict
        ``index``, the point's keys, ``folder``, ``status`` in {"ok",
        "diverged", "failed"}, the :data:`METRIC_COLUMNS` (and those of
        :data:`OPTIONAL_COLUMNS` present) or ``error``.
    """
    yield from _execute(list(jobs), workers, executor, scheduler, None)


def _execute(todo: list, workers: int, executor: str, scheduler, client):
    if executor not in EXECUTORS:
        raise ExecutorError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if scheduler is not None and executor != "dask":
        raise ExecutorError("--scheduler is for --executor dask")
    if not todo:
        return
    if executor in ("threads", "batch"):
        analytic = [job for job in todo if job[2].sim.engine != "mujoco" and not job[2].sim.step_check]
        batched = [job for job in todo if job[2].sim.engine == "mujoco" and not job[2].sim.step_check]
        checked = [job for job in todo if job[2].sim.step_check]
        yield from _processes(analytic, workers)
        yield from _threaded(batched, workers, executor)
        yield from (_run_one(job) for job in checked)
    elif executor == "process":
        yield from _processes(todo, workers)
    elif executor == "dask":
        yield from _dask(todo, workers, scheduler, client)
    else:
        for job in todo:
            yield _run_one(job)


def _processes(jobs: list, workers: int):
    """``jobs`` in ``min(workers, len(jobs))`` worker processes (always child processes)."""
    if not jobs:
        return
    from spa_mj.infra.claim import worker_init

    # a forked worker drops its inherited copy of the study's claim and dies with this process
    with ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs))), initializer=worker_init,
                             initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(_run_one, job): job for job in jobs}
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except BrokenProcessPool:
                yield _row(futures[fut], error="BrokenProcessPool: a worker process died")


def _threaded(jobs: list, workers: int, driver: str = "threads"):
    """MuJoCo jobs on ``workers`` threads of this process; each point written as its run ends."""
    if not jobs:
        return
    from spa_mj.engines.mujoco.batch import iter_batch
    from spa_mj.run.pipeline import validate

    with one_blas_thread():
        assemblies = [validate(job[2]) for job in jobs]
        yield from _threaded_rows(jobs, assemblies, iter_batch(assemblies, workers, driver), workers)


def _threaded_rows(jobs, assemblies, batch, workers: int = 1):
    """The rows of a batch's runs: each run's verdict and its folder.

    A run whose verdict needs refinement (:func:`spa_mj.run.pipeline.would_refine`)
    is refined after the batch has finished: the batch holds the process's
    MuJoCo callbacks while it steps, and one process has one set of them, so
    its refinements could only run one after the other. With ``workers > 1``
    and more than one such point they go to ``workers`` processes instead
    (:func:`_processes`: each point run again from its scenario, refinement
    included; the same bits, since a run does not depend on its executor),
    so deep ladders run side by side.
    """
    from spa_mj.run.pipeline import evaluate, would_refine
    from spa_mj.run.results import write_results

    def finish(i, rec):
        job = jobs[i]
        try:
            rec, doc = evaluate(assemblies[i], rec)
            with atomic_folder(job[3], "run") as tmp:
                write_results(rec, job[2], tmp, plots=job[4], doc=doc)
        except Exception as e:  # one bad point must not abort the study
            return _row(job, error=_error_text(e))
        return _row(job, doc)

    later = []
    for i, rec, exc in batch:
        if exc is not None:
            yield _row(jobs[i], error=_error_text(exc))
        elif would_refine(assemblies[i], rec):
            later.append((i, rec))
        else:
            yield finish(i, rec)
    if workers > 1 and len(later) > 1:
        yield from _processes([jobs[i] for i, _ in later], workers)
        return
    for i, rec in later:
        yield finish(i, rec)


# ------------------------------------------------------------------ dask


def open_dask(workers: int, scheduler: str | None):
    """A connected ``(client, cluster)``: to ``scheduler``, or a new local cluster of
    ``workers`` processes with one thread each on 127.0.0.1 (``cluster`` None for a
    scheduler of the user's). Raises :class:`ExecutorError` when it cannot connect."""
    import logging

    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise ExecutorError(f"--executor dask needs dask[distributed] installed ({exc})") from None
    if scheduler is not None:
        address = check_scheduler(scheduler)
        try:
            return Client(address, timeout=DASK_CONNECT_TIMEOUT, set_as_default=False), None
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"cannot reach the dask scheduler at {address} "
                                f"(within {DASK_CONNECT_TIMEOUT}): {str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__}") from None
    with warnings.catch_warnings():  # its status page moving off a busy port 8787 is no news to the user
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    try:
        return Client(cluster, set_as_default=False), cluster
    except BaseException:
        cluster.close()
        raise


def _dask(jobs: list, workers: int, scheduler, client):
    from distributed import as_completed as dask_completed

    from spa_mj import __version__

    cluster = None
    if client is None:
        client, cluster = open_dask(workers, scheduler)
    futures = {}
    try:
        for job in jobs:
            index, _point, scenario, _folder, plots = job
            fut = client.submit(_dask_point, scenario, plots, __version__, pure=False,
                                key=f"spa-mj-point-{index}-{secrets.token_hex(6)}")
            futures[fut] = job
        for fut in dask_completed(list(futures), loop=client.loop):
            job = futures.pop(fut)
            try:
                result = fut.result()
            except Exception as exc:  # KilledWorker (died too often), a lost scheduler, ...
                yield _row(job, error=_dask_error(exc))
                continue
            finally:
                fut.release()
            if "error" in result:
                yield _row(job, error=result["error"])
                continue
            try:
                with atomic_folder(job[3], "run") as tmp:
                    _write_files(tmp, result["files"])
            except Exception as exc:
                yield _row(job, error=_error_text(exc))
                continue
            yield _row(job, result["doc"])
    finally:
        for fut in futures:
            fut.cancel()
        if cluster is not None:
            client.close()
            cluster.close()


def _dask_error(exc: BaseException) -> str:
    if type(exc).__name__ == "KilledWorker":
        return "KilledWorker: the dask worker running this point died (every allowed attempt)"
    return _error_text(exc)


def _dask_point(scenario, plots: bool, version: str) -> dict:
    """A dask task: run one point, return ``{"doc": metrics, "files": {relpath: bytes}}``
    or ``{"error": text}``. Runs on a worker; writes only a private temporary folder."""
    from spa_mj import __version__

    if version != __version__:
        return {"error": f"the dask worker runs spa-mj {__version__}, the client {version}: install the same "
                         "version everywhere"}
    from spa_mj.infra.durable import clean_stale_tempdirs, private_tempdir

    with _RUN_LOCK:
        clean_stale_tempdirs()  # the folders of this machine's points whose worker was killed
        try:
            with private_tempdir("spa-mj-point-") as tmp:
                doc = _run_into(scenario, tmp, plots)
                files = {}
                for dirpath, _dirs, names in os.walk(tmp):
                    for name in names:
                        p = Path(dirpath) / name
                        files[p.relative_to(tmp).as_posix()] = p.read_bytes()
        except Exception as exc:  # one bad point must not abort the study
            return {"error": _error_text(exc)}
    return {"doc": doc, "files": files}


def _write_files(folder: Path, files: dict) -> None:
    """Write a worker's returned files under ``folder`` (relative paths only)."""
    for rel, data in files.items():
        pp = PurePosixPath(rel)
        if not rel or pp.is_absolute() or ".." in pp.parts or not isinstance(data, bytes):
            raise ValueError(f"a dask worker returned an unsafe file name {rel[:80]!r}")
        target = folder.joinpath(*pp.parts)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
