"""Node processes for the end-to-end tests, waited on by what they announce (a ready file, a
line on stderr, datagrams on a port), never by sleeping a guessed time."""

from __future__ import annotations

import codecs
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

CLI = [sys.executable, "-m", "node.cli"]
# Generous: a loaded machine is slow to start a Python process, a broken node never gets there.
WAIT_S = 30.0
T = TypeVar("T")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ctrl_c_as_at_a_terminal() -> None:
    """In the child, before the node starts: SIGINT as a terminal delivers it. A test run
    started in the background by a non-interactive shell (`cmd &`, nohup) inherits SIGINT
    ignored, and Python then keeps ignoring it, so `interrupt` (Ctrl-C) would do nothing and
    every test that stops a node with it would time out (seen: 6 node tests after 90 s)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Node:
    """One ``mocap-node`` process. Its stderr is read as it comes (from a pipe, or from a
    pseudo-terminal with ``tty=True`` so the command draws its live status line)."""

    def __init__(self, args: list[str], ready_file: Path | None = None, tty: bool = False):
        self.args = args
        self.ready_file = ready_file
        cmd = [*CLI, *args]
        if ready_file is not None:
            cmd += ["--ready-file", str(ready_file)]
        slave = None
        if tty:
            self._fd, slave = os.openpty()
            err: int = slave
        else:
            err = subprocess.PIPE
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            preexec_fn=_ctrl_c_as_at_a_terminal,
        )
        if slave is not None:
            os.close(slave)  # the child holds it; EOF (EIO) on the master once the child exits
        else:
            assert self.proc.stderr is not None
            self._fd = self.proc.stderr.fileno()
        self._text = ""
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        dec = codecs.getincrementaldecoder("utf-8")(errors="replace")
        while True:
            try:
                data = os.read(self._fd, 65536)
            except OSError:  # a pty master reports the child's exit as EIO
                data = b""
            with self._cond:
                self._text += dec.decode(data, final=not data)
                self._cond.notify_all()
            if not data:
                return

    @property
    def stderr(self) -> str:
        with self._cond:
            return self._text

    def _fail(self, what: str) -> AssertionError:
        state = "running" if self.proc.poll() is None else f"exited {self.proc.returncode}"
        return AssertionError(
            f"{' '.join(self.args[:1])}: {what} ({state}); stderr:\n{self.stderr[-3000:]}"
        )

    def wait_until(self, check: Callable[[str], T | None], what: str, timeout: float = WAIT_S) -> T:
        """The first non-None value of ``check(stderr so far)``, re-checked on every output."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                got = check(self._text)
                if got is not None:
                    return got
                left = deadline - time.monotonic()
                if left <= 0 or not self._reader.is_alive():
                    raise self._fail(f"no {what} within {timeout:g} s")
                self._cond.wait(left)

    def wait_status(self, timeout: float = WAIT_S, **at_least: int) -> dict[str, int]:
        """Until the live status line (``tty=True``) shows every counter at least as given."""

        def check(text: str) -> dict[str, int] | None:
            st = status_counters(text)
            ok = st is not None and all(st.get(k, -1) >= v for k, v in at_least.items())
            return st if ok else None

        want = ", ".join(f"{k} >= {v}" for k, v in at_least.items())
        return self.wait_until(check, f"status line with {want}", timeout)

    def wait_ready(self, timeout: float = WAIT_S) -> None:
        """Until the node's ready file exists (it is written atomically) and names this
        process: its link is open, so nothing sent to it from now on is lost unseen."""
        assert self.ready_file is not None, "started without a ready file"
        deadline = time.monotonic() + timeout
        while not self.ready_file.exists():
            if self.proc.poll() is not None:
                raise self._fail("exited before it was ready")
            if time.monotonic() > deadline:
                raise self._fail(f"not ready within {timeout:g} s")
            with self._cond:  # woken early by output (an error, usually)
                self._cond.wait(0.02)
        assert json.loads(self.ready_file.read_text())["pid"] == self.proc.pid

    def finish(self, timeout: float = 90.0) -> str:
        """Wait for a clean exit; its stderr."""
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            self._reader.join(5)
            raise self._fail(f"did not finish within {timeout:g} s") from None
        self._reader.join(5)
        if self.proc.returncode != 0:
            raise self._fail("failed")
        return self.stderr

    def interrupt(self, timeout: float = 90.0) -> str:
        """Ctrl-C (every node stops cleanly on it and writes what it has); its stderr."""
        self.proc.send_signal(signal.SIGINT)
        return self.finish(timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(5)
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        else:
            os.close(self._fd)


class Nodes:
    """The processes of one test; whatever is still running at the end is killed."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.started: list[Node] = []

    def start(self, *args: str, ready: bool = False, tty: bool = False) -> Node:
        """Start ``mocap-node ARGS``; with ``ready``, pass it a ``--ready-file``."""
        rf = self.tmp_path / f"ready-{len(self.started)}.json" if ready else None
        node = Node(list(args), rf, tty)
        self.started.append(node)
        return node

    def close(self) -> None:
        for node in self.started:
            node.kill()


_COUNTER = re.compile(r"\b([a-z]+) (\d+)\b(?!\.)")
_ESCAPE = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # the status line clears itself with ESC [K


def status_counters(text: str) -> dict[str, int] | None:
    """The counters (``frames N``, ``takes N``, ...) of the newest live status line drawn in
    ``text``; only a line whose end has been seen (the next line's carriage return) counts."""
    for line in reversed(re.split(r"[\r\n]", text)[:-1]):
        found = {k: int(v) for k, v in _COUNTER.findall(_ESCAPE.sub("", line))}
        if "frames" in found:
            return found
    return None


def receive_datagrams(port: int, count: int, timeout: float = WAIT_S) -> list[bytes]:
    """Listen on 127.0.0.1:PORT until ``count`` datagrams have arrived, then free the port."""
    got: list[bytes] = []
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        while len(got) < count:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"{len(got)} of {count} datagrams on port {port} in {timeout:g} s"
                )
            s.settimeout(left)
            try:
                got.append(s.recv(65536))
            except TimeoutError:
                continue
    return got
