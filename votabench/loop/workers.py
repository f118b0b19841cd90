"""Worker processes that never outlive their parent, SIGTERM handled like Ctrl-C, and an exit that a
policy call left running cannot turn into an abort.

A worker left behind by a killed ``eval --workers N`` or ``collect --workers N`` keeps its policy (a GPU's
memory with ``--policy hf``), its simulator and the multiprocessing resource tracker alive. Two guards,
both set up first thing in the worker:

* Linux's parent-death signal (``prctl(PR_SET_PDEATHSIG)``): the kernel sends SIGTERM the moment the
  parent dies, even by SIGKILL. It fires when the *thread* that started the worker ends, so workers
  must be started from a thread that outlives them (the runner's and the collector's are).
* A watchdog thread for every platform: it polls the parent pid and exits the process when it changes
  (the worker was re-parented because its parent died).

A policy call abandoned by the runner's watchdog (a step timeout, a second Ctrl-C) keeps running in its
daemon thread. If that thread is inside native code when the interpreter finalizes (torch's kernels,
a model's ``generate``), CPython (before 3.14) ends it with ``pthread_exit``, whose forced unwinding
through C++ ``noexcept`` frames aborts the whole process (``terminate called without an active
exception``, exit 134). :func:`note_abandoned` records such threads and :func:`exit_process` ends the
process with the intended status without finalizing while one of them still runs.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any

PR_SET_PDEATHSIG = 1

_abandoned: list[threading.Thread] = []  # policy calls left running (see the module's docstring)
_abandoned_lock = threading.Lock()


def note_abandoned(thread: threading.Thread) -> None:
    """Record a thread whose call was given up on while it still runs."""
    with _abandoned_lock:
        _abandoned[:] = [t for t in _abandoned if t.is_alive()]
        _abandoned.append(thread)


def abandoned_running() -> list[threading.Thread]:
    """The abandoned threads that are still running."""
    with _abandoned_lock:
        _abandoned[:] = [t for t in _abandoned if t.is_alive()]
        return list(_abandoned)


def exit_process(code: int) -> None:
    """End the process with ``code``: as usual (``SystemExit``), or, while an abandoned call still runs,
    after flushing the standard streams and logs but without finalizing the interpreter (``os._exit``),
    which is what would abort it. Files of the run are closed by then (the runner closes them)."""
    if abandoned_running():
        import logging

        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)
    raise SystemExit(code)


def _set_parent_death_signal(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        rc: int = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        return rc == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Make this worker process exit when the process ``parent_pid`` dies (call it first in the worker)."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the death signal must terminate, whatever was inherited
    _set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        stop = threading.Event()
        while not stop.wait(poll_s):
            if os.getppid() != parent_pid:
                os._exit(1)  # nobody is left to read this worker's results

    threading.Thread(target=watch, name="votabench-parent-watch", daemon=True).start()


@contextlib.contextmanager
def sigterm_as_sigint() -> Iterator[None]:
    """While the block runs, SIGTERM does what SIGINT (Ctrl-C) does: the run stops cleanly and can resume.

    A no-op outside the main thread (signal handlers can only be set there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: Any) -> None:
        handler = signal.getsignal(signal.SIGINT)
        if callable(handler):
            handler(signal.SIGINT, frame)
        else:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def handling_stop_signals(handler: Callable[[int, Any], None]) -> Iterator[None]:
    """While the block runs, ``handler`` handles SIGINT and SIGTERM; the previous handlers come back after.
    Off the main thread, where signals cannot be handled, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def soft_interrupts(
    stop: Callable[[], None], stopping: Callable[[], bool], message: str | None = None
) -> Iterator[None]:
    """While the block runs, SIGINT and SIGTERM call ``stop()`` (the loop finishes its step and stops);
    one arriving while ``stopping()`` raises KeyboardInterrupt (a second Ctrl-C stops at once). With
    ``message``, the first one prints ``SIGNAME: message`` on stderr. Off the main thread, where
    signals cannot be handled, it does nothing."""

    def handler(signum: int, frame: Any) -> None:
        if stopping():
            raise KeyboardInterrupt
        stop()
        if message:
            print(f"\n{signal.Signals(signum).name}: {message}", file=sys.stderr)

    with handling_stop_signals(handler):
        yield
