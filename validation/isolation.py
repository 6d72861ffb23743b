"""Run functions in separate *spawned* processes.

libsumo holds one simulation per process in global state, so every
SUMO run gets a process of its own, started with the ``spawn`` method (never ``fork``:
a forked copy of a process that has loaded libsumo, torch or threads is not safe), and
never a thread.

- :func:`run_isolated` runs ``fn(**kwargs)`` in a fresh process and returns its result,
  or raises :class:`SumoRunError` saying what went wrong: the child raised (its type,
  message and traceback come back), the child died without answering (``os._exit``, a
  segfault in SUMO, the OOM killer: its exit code or signal), or it ran past its timeout
  (it is killed).
- :func:`run_isolated_many` runs many such calls, at most ``max_workers`` at a time, one
  fresh process per call. A failure is reported in that call's result slot
  (:class:`IsolatedResult`) and never takes the other runs down (no shared pool that a
  crash could break).

The parent does no simulation work: it waits on the children's pipes and process
sentinels in one loop (``multiprocessing.connection.wait``), without threads.

The function and its arguments are pickled in the parent, so an unpicklable argument
fails at once with a clear message; the function must be importable by name in the child
(a module-level function, or a ``functools.partial`` of one). By default the child's
stdout and stderr (file descriptors 1 and 2, which SUMO writes to directly) are captured
to a temporary file; on failure its tail is attached to the error as ``output_tail``.

A child dies with its parent: a parent killed without a chance to clean up (SIGKILL, the
OOM killer) would otherwise leave its SUMO child running, reparented to PID 1. On Linux
the child asks the kernel for SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``);
everywhere a watchdog thread also ends it once its parent pid changes.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import signal
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

__all__ = ["SumoRunError", "IsolatedResult", "run_isolated", "run_isolated_many", "invoke"]

#: How much of the captured child output an error carries (characters).
OUTPUT_TAIL_CHARS = 4000
#: Seconds a child gets to exit by itself after it has sent its answer, then it is killed.
EXIT_GRACE_S = 10.0


class SumoRunError(RuntimeError):
    """An isolated run failed.

    ``kind`` is one of ``"exception"`` (the child raised: ``exc_type``, ``exc_message``
    and ``child_traceback`` are set), ``"crash"`` (the child process ended without an
    answer: ``exitcode`` is set, negative for a signal, and ``signal_name``), ``"timeout"``
    (killed after ``timeout_s``) or ``"start"`` (the child could not be started, e.g. the
    function or its arguments cannot be pickled).
    """

    def __init__(
        self, message: str, *, kind: str, label: str | None = None, exitcode: int | None = None,
        exc_type: str | None = None, exc_message: str | None = None, child_traceback: str | None = None,
        output_tail: str = "", timeout_s: float | None = None,
    ) -> None:
        self.kind = kind
        self.label = label
        self.exitcode = exitcode
        self.exc_type = exc_type
        self.exc_message = exc_message
        self.child_traceback = child_traceback
        self.output_tail = output_tail
        self.timeout_s = timeout_s
        self.summary = message
        text = message
        if child_traceback:
            text += "\n--- child traceback ---\n" + child_traceback.rstrip()
        if output_tail.strip():
            text += "\n--- end of child output ---\n" + output_tail.rstrip()
        super().__init__(text)

    @property
    def signal_name(self) -> str | None:
        if self.exitcode is not None and self.exitcode < 0:
            try:
                return signal.Signals(-self.exitcode).name
            except ValueError:
                return f"signal {-self.exitcode}"
        return None

    def __reduce__(self):  # picklable, e.g. to pass results on between processes
        return (_rebuild_error, (self.summary, self.__dict__.copy()))


def _rebuild_error(message: str, state: dict) -> SumoRunError:
    state = dict(state)
    state.pop("summary", None)
    return SumoRunError(message, **state)


@dataclass
class IsolatedResult:
    """One slot of :func:`run_isolated_many`: ``ok`` with ``value``, or ``error``."""

    index: int
    kwargs: Mapping[str, Any]
    ok: bool
    value: Any = None
    error: SumoRunError | None = None
    wall_s: float = 0.0  # seconds from process start to answer (includes interpreter start-up)

    def unwrap(self) -> Any:
        """The value, or raise the run's :class:`SumoRunError`."""
        if not self.ok:
            assert self.error is not None
            raise self.error
        return self.value


def invoke(target: Callable[..., Any], **kwargs: Any) -> Any:
    """``target(**kwargs)``: pass it as ``fn`` to :func:`run_isolated_many` to run a different
    function in each slot (``[{"target": f, ...}, {"target": g, ...}]``); ``target`` itself
    cannot take a keyword argument named ``target``."""
    return target(**kwargs)


# --------------------------------------------------------------------------- child side
#: Seconds between the watchdog's looks at the parent pid.
WATCHDOG_INTERVAL_S = 1.0
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _watch_parent(parent_pid: int, interval_s: float = WATCHDOG_INTERVAL_S) -> None:
    """Return never: end this process as soon as its parent is no longer ``parent_pid``
    (the parent died and the child was reparented)."""
    while os.getppid() == parent_pid:
        time.sleep(interval_s)
    os._exit(1)  # no atexit handlers: a half-used libsumo may crash in them


def _die_with_parent(parent_pid: int | None) -> None:
    """Make this process end when ``parent_pid`` dies, even by SIGKILL. (Strictly, the
    kernel signal comes when the parent's *thread* that started us ends; the parent's
    :func:`run_isolated_many` stays in that thread until its children are done.)"""
    if parent_pid is None:
        return
    if sys.platform.startswith("linux"):
        try:  # the kernel kills us the moment the parent goes, even inside SUMO's C++ code
            libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watchdog below still does it, within WATCHDOG_INTERVAL_S
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    # fallback without prctl (and a second guard with it); needs the GIL, so it may lag a long C call
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="narl-parent-watchdog", daemon=True).start()


def _child_main(conn, payload: bytes, output_path: str | None, parent_pid: int | None = None) -> None:
    """Entry point of the spawned child: unpickle, run, send one answer, exit."""
    _die_with_parent(parent_pid)
    if output_path is not None:
        try:
            fd = os.open(output_path, os.O_WRONLY | os.O_APPEND)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.close(fd)
        except OSError:
            pass
    try:
        conn.send(("started",))  # the spawn bootstrap worked; what follows is the function's doing
        fn, kwargs = pickle.loads(payload)
        result = fn(**kwargs)
    except BaseException as exc:  # noqa: BLE001 -- everything goes back to the parent
        _send_error(conn, exc)
        conn.close()
        os._exit(1)  # skip atexit handlers (a half-initialised libsumo may crash in them)
    try:
        conn.send(("ok", result))
    except BaseException as exc:  # noqa: BLE001 -- e.g. the result cannot be pickled
        _send_error(conn, exc, prefix="the result could not be sent back to the parent: ")
    conn.close()


def _send_error(conn, exc: BaseException, prefix: str = "") -> None:
    tb = traceback.format_exc()
    try:
        conn.send(("err", type(exc).__qualname__, prefix + str(exc), tb))
    except BaseException:  # noqa: BLE001 -- the pipe is gone; the parent reports a crash
        pass


# -------------------------------------------------------------------------- parent side
class _Child:
    """One running child process and its answer pipe."""

    def __init__(self, ctx, fn: Callable, kwargs: Mapping[str, Any], timeout: float | None,
                 capture_output: bool, label: str | None) -> None:
        self.label = label
        self.timeout = timeout
        self.outcome: tuple | None = None  # ("ok", value) | ("error", SumoRunError)
        self.started = False  # the child reached _child_main (spawn bootstrap succeeded)
        self.output_path: str | None = None
        self.proc = None
        try:
            payload = pickle.dumps((fn, dict(kwargs)), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001
            self.outcome = ("error", SumoRunError(
                f"{self._name()}: the function or its arguments cannot be pickled for a spawned process: "
                f"{type(exc).__name__}: {exc}", kind="start", label=label))
            return
        if capture_output:
            fd, self.output_path = tempfile.mkstemp(prefix="narl-isolated-", suffix=".log")
            os.close(fd)
        self.conn, child_conn = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_child_main, args=(child_conn, payload, self.output_path, os.getpid()),
                                name=f"narl-isolated-{label or 'run'}", daemon=True)
        self.t0 = time.monotonic()
        try:
            self.proc.start()
        except Exception as exc:  # noqa: BLE001
            self.proc = None
            self.conn.close()
            self.outcome = ("error", SumoRunError(f"{self._name()}: could not start a spawned process: "
                                                  f"{type(exc).__name__}: {exc}", kind="start", label=label))
            self._cleanup_output()
            return
        finally:
            child_conn.close()  # only the child holds the write end, so its death reads as EOF
        self.deadline = None if timeout is None else self.t0 + timeout
        self.wall_s = 0.0

    def _name(self) -> str:
        return f"isolated run {self.label!r}" if self.label else "isolated run"

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def wait_objects(self) -> list:
        return [] if self.done else [self.conn, self.proc.sentinel]

    def poll(self, now: float) -> bool:
        """Collect the answer, the death or the timeout if there is one; True once done."""
        if self.done:
            return True
        if self.conn.poll(0):
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                msg = None  # died while (or before) sending
            except Exception as exc:  # noqa: BLE001 -- the answer could not be unpickled here
                msg = ("err", type(exc).__qualname__, f"the child's answer could not be unpickled: {exc}",
                       traceback.format_exc())
            if msg is not None and msg[0] == "started":
                self.started = True
                return self.poll(now)
            if msg is not None:
                self._finish_with_message(msg)
                return True
            self._finish_dead()
            return True
        if not self.proc.is_alive():
            # It may have sent its answer just before exiting: look once more.
            if self.conn.poll(0):
                return self.poll(now)
            self._finish_dead()
            return True
        if self.deadline is not None and now >= self.deadline:
            self._kill()
            self._set_error(SumoRunError(f"{self._name()} timed out after {self.timeout:g} s and was killed",
                                         kind="timeout", label=self.label, timeout_s=self.timeout,
                                         output_tail=self._output_tail()))
            return True
        return False

    def _finish_with_message(self, msg: tuple) -> None:
        self.wall_s = time.monotonic() - self.t0
        self.proc.join(EXIT_GRACE_S)
        if self.proc.is_alive():
            self._kill()
        if msg[0] == "ok":
            self.outcome = ("ok", msg[1])
            self._close()
            return
        _, exc_type, exc_message, tb = msg
        self._set_error(SumoRunError(f"{self._name()} raised {exc_type}: {exc_message}", kind="exception",
                                     label=self.label, exitcode=self.proc.exitcode, exc_type=exc_type,
                                     exc_message=exc_message, child_traceback=tb, output_tail=self._output_tail()))

    def _finish_dead(self) -> None:
        self.wall_s = time.monotonic() - self.t0
        self.proc.join(EXIT_GRACE_S)
        code = self.proc.exitcode
        err = SumoRunError("", kind="crash", label=self.label, exitcode=code)
        how = f"was killed by {err.signal_name}" if err.signal_name else f"exited with code {code}"
        if not self.started:
            how += (" before it could run the function (the spawn bootstrap failed, e.g. the parent's "
                    "__main__ module cannot be re-imported; its traceback went to stderr)")
        self._set_error(SumoRunError(f"{self._name()}: the child process {how} without returning a result",
                                     kind="crash", label=self.label, exitcode=code, output_tail=self._output_tail()))

    def _set_error(self, err: SumoRunError) -> None:
        self.outcome = ("error", err)
        self._close()

    def _kill(self) -> None:
        if self.proc is not None and self.proc.is_alive():
            self.proc.kill()
            self.proc.join(EXIT_GRACE_S)

    def _output_tail(self) -> str:
        if not self.output_path:
            return ""
        try:
            with open(self.output_path, "rb") as fh:
                fh.seek(0, os.SEEK_END)
                size = fh.tell()
                fh.seek(max(0, size - OUTPUT_TAIL_CHARS))
                return fh.read().decode("utf-8", "replace")
        except OSError:
            return ""

    def _cleanup_output(self) -> None:
        if self.output_path:
            try:
                os.unlink(self.output_path)
            except OSError:
                pass
            self.output_path = None

    def _close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
        if self.proc is not None:
            try:
                self.proc.close()
            except ValueError:  # still running (should not happen after a kill)
                pass
        self._cleanup_output()

    def abort(self) -> None:
        """Kill a still-running child (parent interrupted) and release its resources."""
        if not self.done and self.proc is not None:
            self._kill()
            self._set_error(SumoRunError(f"{self._name()} was aborted", kind="crash", label=self.label,
                                         exitcode=self.proc.exitcode))


def _check_timeout(timeout: float | None) -> float | None:
    if timeout is None:
        return None
    t = float(timeout)
    if not (t > 0) or t != t:
        raise ValueError(f"timeout must be a positive number of seconds or None, got {timeout!r}")
    return t


def run_isolated(fn: Callable[..., Any], kwargs: Mapping[str, Any] | None = None, *, timeout: float | None = None,
                 capture_output: bool = True, label: str | None = None) -> Any:
    """Run ``fn(**kwargs)`` in a fresh spawned process and return its result.

    Raises :class:`SumoRunError` if the child raised, died without answering, or ran past
    ``timeout`` seconds (then it is killed). ``label`` names the run in messages.
    """
    result = run_isolated_many(fn, [kwargs or {}], max_workers=1, timeout=timeout,
                               capture_output=capture_output, labels=[label] if label else None)[0]
    return result.unwrap()


def run_isolated_many(fn: Callable[..., Any], list_of_kwargs: Sequence[Mapping[str, Any]], max_workers: int | None = None,
                      *, timeout: float | None = None, capture_output: bool = True,
                      labels: Sequence[str] | None = None) -> list[IsolatedResult]:
    """Run ``fn(**kw)`` for every ``kw`` in ``list_of_kwargs``, each in its own spawned process,
    at most ``max_workers`` at a time (default: the number of CPUs).

    Returns one :class:`IsolatedResult` per call, in input order. A call that raises,
    crashes (``os._exit``, a signal) or exceeds ``timeout`` seconds (per run, counted from
    its own start) is reported in its slot; the other runs go on. If the parent is
    interrupted, the running children are killed.
    """
    timeout = _check_timeout(timeout)
    kwargs_list = [dict(k) for k in list_of_kwargs]
    if labels is not None and len(labels) != len(kwargs_list):
        raise ValueError(f"labels has {len(labels)} entries for {len(kwargs_list)} runs")
    if max_workers is None:
        max_workers = os.cpu_count() or 1
    if int(max_workers) < 1:
        raise ValueError(f"max_workers must be >= 1, got {max_workers!r}")
    max_workers = int(max_workers)
    ctx = mp.get_context("spawn")
    results: list[IsolatedResult | None] = [None] * len(kwargs_list)
    active: dict[int, _Child] = {}
    next_index = 0

    def harvest(i: int, child: _Child) -> None:
        kind, payload = child.outcome
        if kind == "ok":
            results[i] = IsolatedResult(i, kwargs_list[i], True, value=payload, wall_s=child.wall_s)
        else:
            results[i] = IsolatedResult(i, kwargs_list[i], False, error=payload, wall_s=getattr(child, "wall_s", 0.0))

    try:
        while next_index < len(kwargs_list) or active:
            while next_index < len(kwargs_list) and len(active) < max_workers:
                i = next_index
                next_index += 1
                label = labels[i] if labels is not None else (None if len(kwargs_list) == 1 else f"#{i}")
                child = _Child(ctx, fn, kwargs_list[i], timeout, capture_output, label)
                if child.done:
                    harvest(i, child)
                else:
                    active[i] = child
            if not active:
                continue
            now = time.monotonic()
            deadlines = [c.deadline for c in active.values() if c.deadline is not None]
            wait_s = None if not deadlines else max(0.0, min(deadlines) - now)
            objects = [o for c in active.values() for o in c.wait_objects()]
            mp_connection.wait(objects, timeout=wait_s)
            now = time.monotonic()
            for i in list(active):
                if active[i].poll(now):
                    harvest(i, active.pop(i))
    finally:
        for child in active.values():
            child.abort()
    return [r for r in results if r is not None]
