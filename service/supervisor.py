"""``cadret serve`` with several processes: N uvicorn servers on one port, kept running.

Each server process binds its own listening socket with ``SO_REUSEPORT``, so the kernel
spreads new connections over the processes by a hash of each connection's addresses.
uvicorn's own ``--workers`` shares one socket instead, and the process that wakes first
accepts every waiting connection, so a client opening its keep-alive connections at once
can land them all on one process (docs/benchmarks/service.md).

The supervisor (the parent) only starts, watches and stops the processes; it never listens
(a socket of the group nobody accepts on would swallow connections). Before starting them it
binds the port once *without* ``SO_REUSEPORT``, which fails when anything else holds the
port, so a second ``cadret serve`` on the same port is refused instead of silently sharing
its traffic. A process that dies is started again (it adopts the session's index, see
service/session.py). One that dies before its server started (a broken configuration), or a
``max_restarts``-th time within a minute, stops the service instead of looping.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import signal
import socket
import struct
import sys
import threading
import time

log = logging.getLogger("cadret.service")


def _address(host: str, port: int):
    """Returns (family, type, proto, address) to listen on (host, port)."""
    family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                      flags=socket.AI_PASSIVE)[0]
    return family, kind, proto, addr


def reuseport_socket(host: str, port: int) -> socket.socket:
    """Returns a TCP socket bound to (host, port) with SO_REUSEADDR and SO_REUSEPORT.

    It is not listening yet: uvicorn's server calls listen() once the app is loaded, and only
    listening sockets receive connections, so none waits in the queue of a process that is
    still importing."""
    family, kind, proto, addr = _address(host, port)
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind(addr)
    except BaseException:
        sock.close()
        raise
    return sock


def check_port_free(host: str, port: int) -> None:
    """Raises ValueError naming the setting when the port is taken."""
    family, kind, proto, addr = _address(host, port)
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT leftovers are fine
        try:
            probe.bind(addr)
        except OSError as exc:
            raise ValueError(f"CADRET_PORT / --port {port}: cannot listen on {host}:{port} ({exc.strerror})") from None


def _follow_parent(parent: int) -> None:  # pragma: no cover - child process
    """Stops this server process (gracefully) once its supervisor is gone, even killed."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os.kill(os.getpid(), signal.SIGTERM)


def _signal_started(server, started) -> None:  # pragma: no cover - child process
    while not server.started and not server.should_exit:
        time.sleep(0.05)
    if server.started:
        started.set()


def server_config(app, settings, **options):
    """Returns the uvicorn configuration of a server process serving ``app`` under
    ``settings``: its header deadline (service/deadlines.py) and the grace of its shutdown
    (the drain is ``draining_server``'s)."""
    import uvicorn

    from service.deadlines import deadline_protocol

    return uvicorn.Config(
        app, host=settings.host, port=settings.port,
        log_level=settings.log_level.lower(), access_log=settings.access_log,
        http=deadline_protocol(settings.header_timeout_s),
        timeout_graceful_shutdown=settings.shutdown_grace_s,
        **options,
    )


# the app's own shutdown after its requests: the index follower's join and the encoder workers
APP_SHUTDOWN_S = 6.0


def stop_seconds(settings) -> float:
    """Returns the longest a server process takes to exit after SIGTERM: the drain, the grace
    for queued connections and requests in flight, and the app's shutdown; compose's
    ``stop_grace_period`` is longer."""
    return settings.drain_s + settings.shutdown_grace_s + APP_SHUTDOWN_S


def accept_queue(sock) -> int:
    """Returns the connections waiting in a listening TCP socket's accept queue (Linux
    ``TCP_INFO``: ``tcpi_unacked`` of a listener, ``ss``'s Recv-Q); 0 where it cannot tell."""
    try:
        info = sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 104)
        return struct.unpack_from("I", info, 24)[0]  # after 8 one-byte fields and 4 u32s
    except (OSError, AttributeError, struct.error):
        return 0


def draining_server(app, config):
    """Returns a uvicorn server that stops without losing a request sent before SIGTERM.

    On the signal it marks ``app`` as draining (/health/ready answers 503, so balancers move
    away) and, for ``drain_s``, keeps accepting with every response closing its connection;
    then it goes on accepting while its listening sockets' accept queues hold connections
    (closing a listener resets what is queued), up to ``shutdown_grace_s``. Only then does it
    stop listening and wait for the requests in flight, for what is left of the grace,
    cancelling those still running after it (a stalled upload)."""
    import uvicorn

    settings = app.state.settings
    grace = config.timeout_graceful_shutdown

    class DrainingServer(uvicorn.Server):
        async def shutdown(self, sockets=None) -> None:
            app.state.draining = True
            self.server_state.lame_duck = True  # connections made from now on close after one answer
            for connection in list(self.server_state.connections):
                connection.retire(within=settings.drain_s / 2)
            await asyncio.sleep(settings.drain_s)
            listeners = [sock for server in self.servers for sock in (server.sockets or ())]
            start = time.monotonic()
            while any(accept_queue(sock) for sock in listeners) and time.monotonic() - start < grace:
                await asyncio.sleep(0.01)
            self.config.timeout_graceful_shutdown = max(0.1, grace - (time.monotonic() - start))
            await super().shutdown(sockets)

    return DrainingServer(config)


def _exit_after_stop() -> None:
    # uvicorn raises the signal it stopped for once more after its shutdown: exit 0 then, as
    # the supervisor does, instead of dying of the default SIGTERM action
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))


def serve(settings) -> None:
    """Runs `cadret serve` with one process until SIGTERM / SIGINT."""
    from service.app import create_app

    app = create_app(settings, freeze_gc=True)
    _exit_after_stop()
    draining_server(app, server_config(app, settings)).run()


def _serve_one(host: str, port: int, parent: int, started) -> None:  # pragma: no cover - child
    """One server process: its own socket, the app built from the CADRET_* environment."""
    from service.app import create_app
    from service.settings import Settings

    # its own process group: a terminal's Ctrl+C reaches only the supervisor, which then
    # stops each process once (a second signal would make uvicorn drop open connections)
    os.setpgid(0, 0)
    threading.Thread(target=_follow_parent, args=(parent,), daemon=True).start()
    sock = reuseport_socket(host, port)
    settings = Settings()
    app = create_app(settings, freeze_gc=True)
    server = draining_server(app, server_config(app, settings))
    threading.Thread(target=_signal_started, args=(server, started), daemon=True).start()
    _exit_after_stop()
    server.run(sockets=[sock])


def _forget_metrics(pid: int) -> None:
    """Drops a dead process's live gauges from the Prometheus multiprocess folder (it could
    not do so itself when it was killed); its counters stay in the sums, as they should."""
    if os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        from prometheus_client import multiprocess

        multiprocess.mark_process_dead(pid)


class Supervisor:
    """Starts ``processes`` server processes, restarts those that die, stops them on
    SIGTERM / SIGINT (each finishes its requests: uvicorn's graceful shutdown)."""

    def __init__(self, processes: int, host: str, port: int, max_restarts: int = 5,
                 stop_timeout: float = 30.0) -> None:
        if processes < 1:
            raise ValueError(f"`processes` must be >= 1, got {processes}")
        self.processes = processes
        self.host, self.port = host, port
        self.max_restarts = max_restarts
        self._restarts: list[float] = []  # times of recent restarts
        self.stop_timeout = stop_timeout
        self._ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no forked torch state
        self._stop = threading.Event()
        self._children: list[tuple[multiprocessing.process.BaseProcess, object]] = []

    def _start_one(self):
        started = self._ctx.Event()  # set by the process once its server accepts connections
        proc = self._ctx.Process(target=_serve_one, name="cadret-server", daemon=False,
                                 args=(self.host, self.port, os.getpid(), started))
        proc.start()
        return proc, started

    def run(self) -> int:
        """Runs until a signal (exit status 0) or a process failing at start (status 1)."""
        check_port_free(self.host, self.port)
        previous = {s: signal.signal(s, lambda *_: self._stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
        status = 0
        try:
            self._children = [self._start_one() for _ in range(self.processes)]
            log.info("supervisor %d: %d server processes on %s:%d (SO_REUSEPORT): pids %s",
                     os.getpid(), self.processes, self.host, self.port,
                     [p.pid for p, _ in self._children])
            while not self._stop.wait(0.5):
                for i, (proc, started) in enumerate(self._children):
                    if proc.is_alive():
                        continue
                    now = time.monotonic()
                    self._restarts = [t for t in self._restarts if now - t < 60.0] + [now]
                    if not started.is_set() or len(self._restarts) >= self.max_restarts:
                        why = "before its server started" if not started.is_set() else (
                            f"the {len(self._restarts)}th time within a minute")
                        log.error("server process %d exited (status %s) %s: stopping", proc.pid, proc.exitcode, why)
                        status = 1
                        self._stop.set()
                        break
                    log.warning("server process %d exited (status %s): starting another", proc.pid, proc.exitcode)
                    _forget_metrics(proc.pid)
                    self._children[i] = self._start_one()
        finally:
            self._shutdown()
            for s, handler in previous.items():
                signal.signal(s, handler)
        return status

    def _shutdown(self) -> None:
        for proc, _ in self._children:
            if proc.is_alive():
                proc.terminate()  # SIGTERM: uvicorn stops accepting and finishes what it has
        deadline = time.monotonic() + self.stop_timeout
        for proc, _ in self._children:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                log.warning("server process %d did not stop in %.0f s: killed", proc.pid, self.stop_timeout)
                proc.kill()
                proc.join(5)
