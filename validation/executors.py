"""Where the SUMO runs of ``narl validate`` execute: a local process pool, or Ray.

Both keep the isolation of :mod:`.isolation`: every SUMO run is a fresh *spawned*
process (libsumo holds one simulation per process), killed past its timeout, and a run
that raises, crashes or times out comes back as a failed :class:`.isolation.IsolatedResult`
for its slot without taking the others down.

- ``"process"`` (the default): :func:`.isolation.run_isolated_many` on this machine,
  ``workers`` at a time.
- ``"ray"``: one Ray task per run (a local Ray by default, ``address`` for a cluster). The
  task is declared with ``max_calls=1``, so the Ray worker process that runs it exits
  afterwards and is never reused, and inside it the run is made by
  :func:`.isolation.run_isolated` in a fresh spawned child, exactly as the pool does
  (same timeout, same error capture). Results are handed back as the tasks finish, so
  the caller can write each one at once. A task that Ray itself loses (a node or worker
  dies) comes back as a failed result naming Ray's error.

:func:`execute` yields ``(index, result)`` pairs in completion order.
"""
from __future__ import annotations

from typing import Any, Callable, Iterator, Mapping, Sequence

from .isolation import IsolatedResult, SumoRunError, run_isolated_many

__all__ = ["EXECUTORS", "execute", "check_executor"]

EXECUTORS = ("process", "ray")


def check_executor(executor: str, address: str | None = None) -> None:
    """A clear error for an unknown executor, ``address`` without Ray, or Ray not installed."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    if address is not None and executor != "ray":
        raise ValueError("--address is for --executor ray (a Ray cluster's address)")
    if executor == "ray":
        from narl_highway.extras import require

        require("ray", "narl validate --executor ray")


def execute(fn: Callable[..., Any], list_of_kwargs: Sequence[Mapping[str, Any]], labels: Sequence[str], *,
            executor: str = "process", workers: int = 1, timeout: float | None = None,
            address: str | None = None) -> Iterator[tuple[int, IsolatedResult]]:
    """Run ``fn(**kw)`` for every ``kw``, each in its own process; yield ``(index, result)``
    as each finishes."""
    if executor == "process":
        w = max(1, int(workers))
        # batches of `workers` so that each result is yielded (and written) soon after it ends
        for start in range(0, len(list_of_kwargs), w):
            batch = list_of_kwargs[start:start + w]
            for i, res in enumerate(run_isolated_many(fn, batch, max_workers=w, timeout=timeout,
                                                      labels=list(labels[start:start + w]))):
                yield start + i, res
        return
    if executor != "ray":
        raise ValueError(f"unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    yield from _execute_ray(fn, list_of_kwargs, labels, workers=workers, timeout=timeout, address=address)


def _ray_task(fn: Callable[..., Any], kwargs: Mapping[str, Any], timeout: float | None, label: str) -> IsolatedResult:
    """The body of one Ray task: the run in a fresh spawned child of this (single-use) worker."""
    return run_isolated_many(fn, [kwargs], max_workers=1, timeout=timeout, labels=[label])[0]


def _execute_ray(fn, list_of_kwargs, labels, *, workers: int, timeout: float | None,
                 address: str | None) -> Iterator[tuple[int, IsolatedResult]]:
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            # a local Ray sized to the workers asked for; no dashboard (nothing to serve in CI)
            ray.init(num_cpus=max(1, int(workers)), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    # max_calls=1: the worker process exits after its one task (never reused by another run);
    # max_retries=0: retries are the caller's, so that every failure is recorded
    task = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(_ray_task)
    refs = {task.remote(fn, dict(kw), timeout, lab): i for i, (kw, lab) in enumerate(zip(list_of_kwargs, labels))}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = refs[ref]
                try:
                    res = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 -- Ray lost the task: a failed run, the others go on
                    res = IsolatedResult(i, list_of_kwargs[i], False,
                                         error=SumoRunError(f"{labels[i]}: Ray task failed: {type(exc).__name__}: "
                                                            f"{(str(exc).splitlines() or [''])[0]}",
                                                            kind="crash", label=labels[i]))
                res.index = i
                yield i, res
    finally:
        for ref in pending:  # interrupted: the runs still queued or in flight are cancelled
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()
