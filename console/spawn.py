"""Find the headless service a console should attach to, or start one that outlives it.

`fieldwatch console --config F` on a real robot does not run the engine in its own process:
an SSH session that drops would take the engine (and the monitoring) with it. It attaches
to the `fieldwatch serve` answering on the configuration's control socket, and when none
does, starts one detached from the terminal (a session of its own, stdin from /dev/null,
its log appended to `serve.log` in the data directory), waits for it to answer, and
attaches to that.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from core.config import Config
from core.errors import FieldwatchError
from core.paths import data_dir as resolve_data_dir

START_TIMEOUT_S = 15.0
"""How long a console waits for the service it started to answer on its socket."""
LOG_NAME = "serve.log"


def socket_path(config: Config) -> Path:
    """The control socket `fieldwatch serve --config` listens on for this configuration."""
    from console.service import default_socket_path

    return config.service.socket if config.service.socket is not None else default_socket_path()


def listening(path: str | Path, timeout_s: float = 1.0) -> bool:
    """True when something accepts connections on the Unix socket `path`."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(timeout_s)
    try:
        probe.connect(str(path))
    except OSError:
        return False
    finally:
        probe.close()
    return True


def service_answers(path: str | Path, timeout_s: float = 3.0) -> bool:
    """True when a fieldwatch service on `path` sends its snapshot within `timeout_s`.

    Through `SocketClient`, with its checks: a socket that may be another user's raises
    `UntrustedSocket` (never attached to, never shadowed by a service of ours).
    """
    from console.socket_client import ServiceUnavailable, SocketClient, UntrustedSocket

    async def probe() -> bool:
        client = SocketClient(str(path))
        try:
            snapshot = await asyncio.wait_for(client.connect(), timeout_s)
        finally:
            with contextlib.suppress(Exception):
                await client.close()
        return isinstance(snapshot, dict) and snapshot.get("type") == "snapshot"

    try:
        return asyncio.run(probe())
    except UntrustedSocket:
        raise
    except (ServiceUnavailable, TimeoutError, OSError, ValueError, FieldwatchError):
        return False


@dataclass
class Started:
    """A `fieldwatch serve` this console started."""

    process: subprocess.Popen[bytes]
    log_path: Path

    @property
    def pid(self) -> int:
        return self.process.pid


def start_service(config_file: str | Path, sock: Path, data_dir: Path) -> Started:
    """`fieldwatch serve --config F --socket S`, detached: it outlives this terminal.

    A new session (no controlling terminal, so no hang-up reaches it), stdin from
    /dev/null, stdout and stderr appended to `serve.log` in `data_dir`.
    """
    log_path = data_dir / LOG_NAME
    cmd = [
        sys.executable,
        "-m",
        "console",
        "serve",
        "--config",
        str(Path(config_file).resolve()),
        "--socket",
        str(sock),
    ]
    try:
        out = open(log_path, "ab")  # noqa: SIM115 (handed to the child, closed below)
    except OSError as exc:
        raise FieldwatchError(f"cannot write the service log {log_path}: {exc}") from None
    with out:
        stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        out.write(f"--- {stamp} started by fieldwatch console (pid {os.getpid()})\n".encode())
        out.flush()
        try:
            # Not the console's systemd unit, should it have one: the service is no part of it.
            env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
            process = subprocess.Popen(
                cmd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=out,
                start_new_session=True,
                close_fds=True,
            )
        except OSError as exc:
            raise FieldwatchError(f"cannot start fieldwatch serve: {exc}") from None
    return Started(process, log_path)


def wait_until_answering(sock: Path, started: Started, timeout_s: float = START_TIMEOUT_S) -> None:
    """Wait until a service answers on `sock`; raise if `started` ends first or time is up
    (it is then stopped: it never runs on unseen)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if service_answers(sock, timeout_s=1.0):
                return  # ours, or one that won a race to the socket: either will do
        except FieldwatchError:
            stop_started(started)  # a socket we must not use: ours is not wanted either
            raise
        code = started.process.poll()
        if code is not None:
            raise FieldwatchError(
                f"fieldwatch serve exited (status {code}) before answering on {sock}: "
                f"{_last_line(started.log_path)} (log: {started.log_path})"
            )
        if time.monotonic() >= deadline:
            stop_started(started)
            raise FieldwatchError(
                f"fieldwatch serve did not answer on {sock} within {timeout_s:g} s; "
                f"stopped it (log: {started.log_path})"
            )
        time.sleep(0.1)


def stop_started(started: Started, timeout_s: float = 10.0) -> None:
    """SIGTERM (the service stops its robot first), then SIGKILL if it does not end."""
    process = started.process
    if process.poll() is not None:
        return
    with contextlib.suppress(OSError):
        process.terminate()
    try:
        process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(OSError):
            process.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout_s)


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "no log"
    return lines[-1] if lines else "no output"


def ensure_service(config: Config, config_file: str | Path) -> tuple[Path, str]:
    """The socket of a service for `config` that answers now, and one line saying whether
    it was running already or has just been started (and where its log goes)."""
    sock = socket_path(config)
    if service_answers(sock):
        return sock, f"attached to the fieldwatch service already running on {sock}"
    # (A missing or unsafe socket directory is the service's to report: its last log line.)
    directory = resolve_data_dir(config.storage.data_dir)
    started = start_service(config_file, sock, directory)
    wait_until_answering(sock, started)
    return sock, (
        f"no service was running on {sock}: started fieldwatch serve (pid {started.pid}, "
        f"log {started.log_path}), which keeps running when this console ends; attached to it"
    )
