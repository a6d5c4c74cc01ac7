"""Flights labelled side by side (``vswarm label --jobs N``): one process per flight at a time.

A flight is labelled by one process from start to end (the subtractor must see its frames in
order), so flights, not frames, are what run in parallel; each process writes its flight's
files exactly as one process alone would. What must stay in order (``data.yaml``, whose
val_fraction split depends on the order flights join) is done here, in the parent, in the
order the flights were given. Workers post their progress and warnings on a queue the parent
reads, so the bars and warnings show as they happen.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import queue
import signal
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import cv2

from ..errors import VswarmError

_posted: Any = None  # the worker's queue to the parent (set by _start_worker)


def default_jobs() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


class WorkerDied(VswarmError, RuntimeError):
    """A worker process ended without a result (killed, or out of memory) while ``task``
    (its index) was the first not handed on."""

    def __init__(self, task: int):
        super().__init__(f"a worker process died (killed, or out of memory) at task {task + 1}")
        self.task = task


def _start_worker(q, threads: int) -> None:
    global _posted
    _posted = q
    # The cores shared out: each of N workers' OpenCV (KNN) on cores / N threads, not on all
    # of them (per-pixel work: the same masks on any number of threads).
    cv2.setNumThreads(threads)
    if sys.platform == "linux":  # die with the parent: a killed `vswarm label` leaves no worker
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def post(*message) -> None:
    """From a worker: send ``message`` to the parent's ``on_message``."""
    _posted.put(message)


def run_in_order(
    fn: Callable,
    tasks: Sequence,
    jobs: int,
    on_message: Callable[..., None],
    on_result: Callable[[int, Any], None],
) -> None:
    """``fn(task, post)`` for every task, in ``jobs`` processes (here, in this process, for
    one job or one task); ``post(*message)`` reaches ``on_message(*message)`` here.
    ``on_result(i, result)`` is called in task order, each as soon as the tasks before it are
    done. A task that raises lets the running ones finish (cancelling those not started),
    hands on every result that came back, then raises its error."""
    if jobs <= 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            on_result(i, fn(task, on_message))
        return
    ctx = multiprocessing.get_context("spawn")  # no forked copies of the parent's threads
    q = ctx.Queue()
    workers = min(jobs, len(tasks))
    threads = max(1, default_jobs() // workers)
    with ProcessPoolExecutor(
        workers, ctx, initializer=_start_worker, initargs=(q, threads)
    ) as pool:
        futures: list[Future] = [pool.submit(_call, fn, task) for task in tasks]
        handed = 0
        failed: BaseException | None = None
        while handed < len(futures):
            _drain(q, on_message, timeout=0.1)
            while handed < len(futures) and futures[handed].done():
                error = futures[handed].exception()
                if error is not None:
                    failed = error
                    break
                on_result(handed, futures[handed].result())
                handed += 1
            if failed is not None:
                break
        if failed is not None:
            for f in futures:
                f.cancel()
            for i, f in enumerate(futures[handed + 1 :], start=handed + 1):
                if not f.cancelled() and f.exception() is None:
                    on_result(i, f.result())
    _drain(q, on_message, timeout=0.0)
    if isinstance(failed, BrokenProcessPool):
        raise WorkerDied(handed) from failed
    if failed is not None:
        raise failed


def _call(fn: Callable, task):
    return fn(task, post)


def _drain(q, on_message: Callable[..., None], timeout: float) -> None:
    """Hand on every message waiting, after waiting up to ``timeout`` for the first."""
    try:
        message = q.get(timeout=timeout) if timeout else q.get_nowait()
        while True:
            on_message(*message)
            message = q.get_nowait()
    except queue.Empty:
        return
