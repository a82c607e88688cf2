"""A sweep over several processes (one per host, say) with ``jax.distributed``.

Every process runs the same sweep file.  Process 0 alone reads the results folder (for
``--resume``) and decides which chunks are left; that decision is broadcast, so the other
hosts need no shared file system.  The remaining chunks are dealt round-robin: in round
``r`` process ``p`` runs chunk ``todo[r * N + p]`` on its local devices (one program,
compiled on each process for its own devices).  After each round the per-world metrics of
all processes are gathered (:func:`jax.experimental.multihost_utils.process_allgather`),
and only process 0 writes ``results.csv`` (after every round, so that a killed sweep
resumes) and ``best.yaml``.  Every process checks first that all run the same sweep on the
same number of local devices.

:func:`resolve` reads the launch settings from flags or the standard variables
``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` (a flag wins).
:func:`initialize` must run before anything else touches JAX.  ``jax.distributed``
aborts the process when a peer does not turn up, so the processes first meet on the
coordinator's port (:func:`rendezvous`): a wrong address, a missing or inconsistent
process is one error line on every process that notices it.

If a process dies later, the others stop at the next gather when the coordination service
notices (``jax.distributed``'s heartbeat timeout), and ``--resume`` finishes the sweep.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from bhr6p_jax.errors import ConfigError

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"
INIT_TIMEOUT_S = 300.0  # jax.distributed's default wait for every process to join
_RETRY_S = 0.2  # between attempts to reach the coordinator
_HELLO_TIMEOUT_S = 10.0  # for a connection to say who it is, and to hang up after the answer
_HELLO = "bhr6p-sweep"
_GO = b"go\n"


class DistributedError(RuntimeError):
    """The processes could not be joined; the message is one line."""


@dataclass(frozen=True)
class Launch:
    """Where process 0 listens (``HOST:PORT``), how many processes join, which one this is."""

    coordinator: str
    num_processes: int
    process_id: int

    @property
    def host(self) -> str:
        return self.coordinator.rpartition(":")[0].strip("[]")

    @property
    def port(self) -> int:
        return int(self.coordinator.rpartition(":")[2])


def _integer(text: str, key: str, lo: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"{key}: expected an integer, got {text!r}") from None
    if value < lo:
        raise ConfigError(f"{key}: expected an integer >= {lo}, got {value}")
    return value


def resolve(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
            environ: Mapping[str, str] = os.environ) -> Launch:
    """The launch settings from flags, else from ``JAX_COORDINATOR_ADDRESS``,
    ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``.

    Raises:
      ConfigError: a setting missing, a malformed address or number, or a process id
        outside ``[0, N)``.
    """
    names = {
        "coordinator": ("--coordinator", ENV_COORDINATOR),
        "num_processes": ("--num-processes", ENV_NUM_PROCESSES),
        "process_id": ("--process-id", ENV_PROCESS_ID),
    }
    given = {"coordinator": coordinator, "num_processes": num_processes, "process_id": process_id}
    values: dict[str, Any] = {}
    for field_name, (flag, env) in names.items():
        if given[field_name] is not None:
            values[field_name] = (given[field_name], flag)
        elif environ.get(env, "").strip():
            values[field_name] = (environ[env].strip(), env)
    missing = [f"{names[k][0]} (or {names[k][1]})" for k in names if k not in values]
    if missing:
        raise ConfigError(f"--distributed: missing {', '.join(missing)}")
    address, where = values["coordinator"]
    host, sep, port = str(address).rpartition(":")
    if not sep or not host.strip("[]") or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"{where}: expected HOST:PORT, got {address!r}")
    n_value, n_where = values["num_processes"]
    n = n_value if isinstance(n_value, int) else _integer(n_value, n_where, 1)
    if n < 1:
        raise ConfigError(f"{n_where}: expected an integer >= 1, got {n}")
    i_value, i_where = values["process_id"]
    i = i_value if isinstance(i_value, int) else _integer(i_value, i_where, 0)
    if not 0 <= i < n:
        raise ConfigError(f"{i_where}: {i} is outside [0, {n - 1}] for {n} processes")
    return Launch(str(address), n, i)


def _read_line(conn: socket.socket, deadline: float) -> str:
    data = b""
    while not data.endswith(b"\n"):
        conn.settimeout(max(deadline - time.monotonic(), 0.01))
        chunk = conn.recv(256)
        if not chunk:
            break
        data += chunk
    return data.decode(errors="replace").strip()


def _serve(launch: Launch, deadline: float) -> None:
    """Process 0: wait for processes 1..N-1 to say hello, then tell each to go on (or why not)."""
    family = socket.AF_INET6 if socket.has_dualstack_ipv6() else socket.AF_INET
    try:
        server = socket.create_server(("", launch.port), family=family, dualstack_ipv6=family == socket.AF_INET6)
    except OSError as err:
        raise DistributedError(f"process 0 cannot listen on port {launch.port}: {err.strerror or err}") from None
    joined: dict[int, socket.socket] = {}
    answer = _GO
    try:
        while len(joined) < launch.num_processes - 1:
            server.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                conn, _ = server.accept()
            except socket.timeout:
                absent = [p for p in range(1, launch.num_processes) if p not in joined]
                raise DistributedError(f"process {absent[0]} of {launch.num_processes} did not join "
                                       f"{launch.coordinator} in time") from None
            try:
                hello = _read_line(conn, min(deadline, time.monotonic() + _HELLO_TIMEOUT_S))
            except OSError:
                hello = ""
            word, n, pid = (hello.split() + ["", "", ""])[:3]
            if word != _HELLO:  # not one of ours (a port scan, say): ignore it
                conn.close()
                continue
            if n != str(launch.num_processes):
                problem = f"process {pid} counts {n} processes, process 0 counts {launch.num_processes}"
            elif not pid.isdigit() or not 0 < int(pid) < launch.num_processes:
                problem = f"process {pid} is outside 1..{launch.num_processes - 1}"
            elif int(pid) in joined:
                problem = f"two processes say they are process {pid}"
            else:
                joined[int(pid)] = conn
                continue
            joined[-1] = conn  # told below, like the others
            answer = f"error {problem}\n".encode()
            raise DistributedError(problem)
    finally:
        if answer == _GO and len(joined) < launch.num_processes - 1:
            answer = b"error process 0 stopped waiting for the others\n"
        for conn in joined.values():
            try:
                conn.sendall(answer)
                _read_line(conn, min(deadline, time.monotonic() + _HELLO_TIMEOUT_S))  # they hang up first
            except OSError:  # it has its answer or is gone; how it hangs up does not matter
                pass
            conn.close()
        server.close()


def _join(launch: Launch, deadline: float) -> None:
    """Processes 1..N-1: say hello to process 0 and wait for it to answer."""
    while True:
        try:
            conn = socket.create_connection((launch.host, launch.port),
                                            timeout=max(deadline - time.monotonic(), 0.01))
            break
        except OSError:
            if time.monotonic() >= deadline:
                raise DistributedError(f"no process 0 listening at {launch.coordinator} in time") from None
            time.sleep(_RETRY_S)
    with conn:
        try:
            conn.sendall(f"{_HELLO} {launch.num_processes} {launch.process_id}\n".encode())
            reply = _read_line(conn, deadline)
        except socket.timeout:
            raise DistributedError(f"process 0 at {launch.coordinator} did not answer in time") from None
        except OSError as err:
            raise DistributedError(f"process 0 at {launch.coordinator} hung up: {err.strerror or err}") from None
    if reply.startswith("error "):
        raise DistributedError(f"process 0: {reply[len('error '):]}")
    if reply != "go":
        raise DistributedError(f"process 0 at {launch.coordinator} answered {reply!r}")


def rendezvous(launch: Launch, timeout_s: float = INIT_TIMEOUT_S) -> None:
    """Meet every process on the coordinator's port (plain TCP), within ``timeout_s``.

    Raises:
      DistributedError: a process did not turn up, or they disagree on the process count.
    """
    if launch.num_processes == 1:
        return
    deadline = time.monotonic() + timeout_s
    (_serve if launch.process_id == 0 else _join)(launch, deadline)


def initialize(launch: Launch, timeout_s: float = INIT_TIMEOUT_S) -> None:
    """Join the processes (:func:`rendezvous`, then ``jax.distributed.initialize``), before any
    other use of JAX.  CPU processes gather their metrics through Gloo collectives.

    Raises:
      DistributedError: the processes did not join (one line).
    """
    import jax

    t0 = time.monotonic()
    rendezvous(launch, timeout_s)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator_address=launch.coordinator, num_processes=launch.num_processes,
            process_id=launch.process_id, cluster_detection_method="deactivate",
            initialization_timeout=max(int(timeout_s - (time.monotonic() - t0)), 1))
    except Exception as err:  # noqa: BLE001 - every failure to join is reported as one line
        text = str(err).strip()
        first = text.splitlines()[0] if text else type(err).__name__
        raise DistributedError(f"jax.distributed.initialize failed (process {launch.process_id} of "
                               f"{launch.num_processes}, coordinator {launch.coordinator}): {first}") from None


# -- how a sweep's chunks are shared -----------------------------------------------------------


class Local:
    """One process: every chunk runs here, in order, and this process writes the results."""

    index = 0
    count = 1
    writer = True

    def agree(self, decide: Callable[[], Any]) -> Any:
        return decide()

    def check_same(self, what: str, value: str) -> None:
        return None

    def chunks(self, todo: Sequence[int], run_chunk: Callable[[int], dict], empty: dict) -> Iterator[tuple[int, dict]]:
        for c in todo:
            yield c, run_chunk(c)

    def finish(self) -> None:
        return None


LOCAL = Local()


@contextlib.contextmanager
def _c_stdout_to_stderr():
    """Point file descriptor 1 at stderr for the duration (output of C++ code included)."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


class Processes:
    """The processes joined by :func:`initialize`; process 0 decides and writes."""

    def __init__(self):
        import jax
        from jax.experimental import multihost_utils

        self.index = jax.process_index()
        self.count = jax.process_count()
        self.writer = self.index == 0
        # The first collective connects Gloo, which announces that on the C stdout; stdout
        # belongs to the table and the JSON, so the announcement goes to stderr.
        with _c_stdout_to_stderr():
            multihost_utils.process_allgather(np.zeros(1, np.uint8))

    def _broadcast_bytes(self, payload: bytes) -> bytes:
        from jax.experimental import multihost_utils

        size = int(np.asarray(multihost_utils.broadcast_one_to_all(np.array([len(payload)], np.int32)))[0])
        buf = np.zeros(size, np.uint8)
        if self.writer:
            buf[:] = np.frombuffer(payload, np.uint8)
        return bytes(np.asarray(multihost_utils.broadcast_one_to_all(buf), np.uint8))

    def agree(self, decide: Callable[[], Any]) -> Any:
        """Process 0's ``decide()`` (JSON data) for every process.  If it raises ConfigError or
        OSError (a results folder it cannot read), process 0 raises that and the others a
        ConfigError that quotes it."""
        payload, failure = b"", None
        if self.writer:
            try:
                payload = json.dumps({"value": decide()}).encode()
            except (ConfigError, OSError) as err:
                failure = err
                payload = json.dumps({"error": str(err)}).encode()
        message = json.loads(self._broadcast_bytes(payload))
        if failure is not None:
            raise failure
        if "error" in message:
            raise ConfigError(f"process 0: {message['error']}")
        return message["value"]

    def check_same(self, what: str, value: str) -> None:
        """Raise ConfigError on every process unless all hold the same ``value``."""
        from jax.experimental import multihost_utils

        digest = np.frombuffer(hashlib.sha256(value.encode()).digest(), np.uint8)
        every = np.asarray(multihost_utils.process_allgather(digest))
        differ = [p for p in range(self.count) if not np.array_equal(every[p], every[0])]
        if differ:
            raise ConfigError(f"--distributed: process {differ[0]} has another {what} than process 0")

    def chunks(self, todo: Sequence[int], run_chunk: Callable[[int], dict], empty: dict) -> Iterator[tuple[int, dict]]:
        """Round ``r``: process ``p`` runs ``todo[r * count + p]`` (or sends ``empty``); every
        process receives all of the round's metrics, in the order of ``todo``."""
        from jax.experimental import multihost_utils

        for start in range(0, len(todo), self.count):
            group = list(todo[start:start + self.count])
            local = run_chunk(group[self.index]) if self.index < len(group) else empty
            try:
                gathered = multihost_utils.process_allgather(local)
            except Exception as err:  # noqa: BLE001 - a peer that died surfaces here, as XLA's error
                text = str(err).strip().strip("'\"")
                raise DistributedError(f"gathering chunks {group} failed, a process may have stopped "
                                       f"(--resume finishes the sweep): {text.splitlines()[0] if text else err!r}"
                                       ) from None
            for p, c in enumerate(group):
                yield c, {k: np.asarray(v[p]) for k, v in gathered.items()}

    def finish(self) -> None:
        """Wait for every process, so that none leaves while another still gathers."""
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("bhr6p sweep finished")
