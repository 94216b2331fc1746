"""A stage of the loop in a child interpreter of its own, served over two pipes.

Why processes: the loop's stages are numpy and C++ calls between short stretches of Python, and several
of those C++ libraries (small_gicp) hold Python's GIL while they run. Two threads then take turns
rather than run side by side: a filter thread beside a busy main thread ran at half its speed on this
project's 2-core machine (docs/frontend.md "Processes"). A child process has its own GIL.

:class:`Child` starts ``python -m MODULE`` (a fresh interpreter, not ``multiprocessing``'s spawn, which
re-imports the caller's ``__main__`` and so breaks a user's script without a main guard), sends it
``("init", args)`` and then requests ``(name, args)``; the module's ``__main__`` calls :func:`serve`
with a factory that builds the object whose methods answer them. Replies are pickled back in order;
an exception in the child comes back as :class:`ChildError` with its traceback. One request is in
flight at a time: a new one first collects the last.
"""

from __future__ import annotations

import os
import subprocess
import sys
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from slam_movable.errors import SlamMovableError


class ChildError(SlamMovableError):
    """A child process of the loop failed or exited."""


class Pending:
    """A request handed to a child; :meth:`result` waits for its reply (once; later calls repeat it)."""

    def __init__(self, child: Child):
        self._child = child
        self._done = False
        self._value: Any = None

    def result(self) -> Any:
        if not self._done:
            self._value = self._child._reply(self)
            self._done = True
        return self._value


class Child:
    """``python -m module`` serving the object its :func:`serve` factory builds from ``init_args``.
    ``what`` names it in errors. :meth:`close` (or the context manager) stops it."""

    def __init__(self, module: str, what: str, *init_args: Any):
        self.what = what
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        for fd in (to_child_w, from_child_w):
            _widen(fd)
        root = str(Path(__file__).resolve().parents[1])  # the checkout this package is imported from
        env = dict(os.environ)
        paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        env["PYTHONPATH"] = os.pathsep.join([root, *paths])
        self._proc = subprocess.Popen([sys.executable, "-m", module, str(to_child_r), str(from_child_w)],
                                      pass_fds=(to_child_r, from_child_w), env=env, close_fds=True)
        os.close(to_child_r)
        os.close(from_child_w)
        self._send = Connection(to_child_w, readable=False)
        self._recv = Connection(from_child_r, writable=False)
        self._pending: Pending | None = None
        self._closed = False
        self.call("init", *init_args)  # sent now; the child loads while the caller goes on

    def call(self, name: str, *args: Any, pending: Pending | None = None) -> Pending:
        """Send request ``name(*args)``; returns at once (``pending``: the handle to return)."""
        if self._closed:
            raise ChildError(f"the {self.what} process is closed")
        if self._pending is not None:
            self._pending.result()
        pending = pending or Pending(self)
        try:
            self._send.send((name, args))
        except OSError as exc:
            raise self._died(f"sending '{name}'") from exc
        self._pending = pending
        return pending

    def wait_ready(self) -> None:
        """Wait until the child has built its object (the ``init`` request): its start-up (a fresh
        interpreter's imports, the object's construction) is then over before the caller's loop begins
        instead of competing with its first frames, and a failing start raises here."""
        if self._pending is not None:
            self._pending.result()

    def _reply(self, pending: Pending) -> Any:
        if pending is not self._pending:
            raise ChildError(f"the {self.what} process's replies were taken out of order")
        self._pending = None
        try:
            ok, value = self._recv.recv()
        except (EOFError, OSError) as exc:
            raise self._died("waiting for a reply") from exc
        if not ok:
            raise ChildError(f"the {self.what} process failed: {value}")
        return value

    def _died(self, doing: str) -> ChildError:
        code = self._proc.poll()
        state = "still running" if code is None else f"exit code {code}"
        return ChildError(f"the {self.what} process failed ({state}) while {doing}: killed, out of "
                          "memory, or see its error above")

    def close(self) -> None:
        """Stop the child: its pipes are closed (it exits on the end of its input, or when a reply of a
        request still running finds no reader); waits for it, and kills it after 10 s."""
        if self._closed:
            return
        self._closed = True
        for c in (self._send, self._recv):
            c.close()
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()


def _widen(fd: int, size: int = 1 << 20) -> None:
    """Give a pipe a 1 MiB buffer where the system allows it (Linux ``F_SETPIPE_SZ``): a 2 MB scan then
    crosses in two writes instead of thirty-two 64 KiB round trips between the processes."""
    try:
        import fcntl

        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), size)
    except (ImportError, OSError):
        pass  # another system, or a lower limit: the default buffer works, only slower


def serve(factory: Callable[..., Any], argv: list[str] | None = None) -> None:
    """The child's loop (its module's ``__main__``): ``init`` builds ``factory(*args)``, then each
    request is a method of it; returns when the parent closes its end (:meth:`Child.close`)."""
    argv = sys.argv if argv is None else argv
    inbox, outbox = Connection(int(argv[1]), writable=False), Connection(int(argv[2]), readable=False)
    obj: Any = None
    while True:
        try:
            name, args = inbox.recv()
        except EOFError:
            return
        try:
            if name == "init":
                obj, value = factory(*args), None
            elif obj is None:
                raise RuntimeError(f"'{name}' before 'init'")
            else:
                value = getattr(obj, name)(*args)
            reply = (True, value)
        except Exception as exc:  # handed to the parent, raised there
            reply = (False, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        try:
            outbox.send(reply)
        except OSError:  # the parent closed the pipe: it does not want the reply
            return
