"""The job's side of the worker (:mod:`allanflow.runtime.worker`): hand a stage command to the run's worker.

A job's process is the ordinary console script (:func:`allanflow.cli.main`). Before it imports anything
heavy it asks the worker whose socket the environment names (ALLANFLOW_WORKER) to run its command: it
checks that the socket is its own user's, in a folder no one else may enter, listened on by its own user,
and sends its arguments, working folder, environment, umask, resource limits, niceness and credentials
with its three standard streams; then it waits for the child's exit status, passing on the signals it
gets. This module imports the standard library's lighter modules only: every job pays its imports.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import socket
import stat
import struct
import sys

ENV = "ALLANFLOW_WORKER"  # the socket's path, in the environment of every job of the run ("off": none)
COMMANDS = ("ingest", "checks", "trim", "allan", "fit", "export", "report", "compare")
# resource limits a child takes on (lowering its own, inherited from the worker); the address-space,
# data and stack limits cannot be (the child already holds the worker's warm memory and stack), so a
# job with one other than the worker's runs in its own process
RLIMITS = (
    "RLIMIT_FSIZE",
    "RLIMIT_NOFILE",
    "RLIMIT_CPU",
    "RLIMIT_CORE",
    "RLIMIT_NPROC",
    "RLIMIT_MEMLOCK",
    "RLIMIT_AS",
    "RLIMIT_DATA",
    "RLIMIT_STACK",
    "RLIMIT_RSS",
    "RLIMIT_LOCKS",
    "RLIMIT_SIGPENDING",
    "RLIMIT_MSGQUEUE",
)
RLIMITS = tuple(name for name in RLIMITS if hasattr(resource, name))
PASSED_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT)
REPLY_WAIT_S = 60.0  # for the child's pid: a child that starts later finds the job gone and ends


def identity() -> str:
    """The interpreter and package a process runs: a job is only served by a worker running the same."""
    import allanflow

    return json.dumps([sys.executable, os.path.dirname(os.path.abspath(allanflow.__file__))])


def forward(argv: list[str]) -> int | None:
    """Run a stage command in the run's worker; its exit status, or None when no worker serves it
    (none is running, its socket is not one of this user's private folders, or it refuses the job):
    the caller then runs the command itself."""
    path = os.environ.get(ENV)
    if not path or path == "off" or not argv or argv[0] not in COMMANDS or not private_socket(path):
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(REPLY_WAIT_S)  # a worker that does not answer is as good as none
    try:
        sock.connect(path)
        if peer_uid(sock) != os.geteuid():  # the process listening is another user's: never hand it a job
            raise ConnectionRefusedError
        request = {"argv": argv, "identity": identity(), **process_state()}
        socket.send_fds(sock, [frame(request)], [0, 1, 2])
        reply = read_frame(sock)
    except OSError:
        sock.close()
        return None
    if not reply or "pid" not in reply:  # refused: see the worker's log for why
        sock.close()
        return None
    sock.settimeout(None)  # the job takes as long as it takes
    return _wait_for_child(sock, reply["pid"])


def process_state() -> dict:
    """What of this process a child must take on to behave as this process would: its folder,
    environment, umask, resource limits, niceness and the signals it ignores; and its credentials
    (:func:`credentials`), which a child cannot take on, so the worker compares them."""
    mask = os.umask(0)
    os.umask(mask)
    return {
        "cwd": os.getcwd(),
        "env": dict(os.environ),
        "umask": mask,
        "limits": {name: list(resource.getrlimit(getattr(resource, name))) for name in RLIMITS},
        "nice": os.getpriority(os.PRIO_PROCESS, 0),
        "ignored": [int(s) for s in PASSED_SIGNALS if signal.getsignal(s) == signal.SIG_IGN],
        "credentials": credentials(),
    }


# the namespaces that decide what a process may do and which files it sees
NAMESPACES = ("mnt", "user")
# the lines of /proc/self/status that say what a process may do beyond its user id
PRIVILEGE_LINES = ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb", "NoNewPrivs", "Seccomp")


def credentials() -> dict:
    """What a forked child cannot take on from a job, beside its user id: its group ids, capabilities,
    no-new-privileges and seccomp modes, and its mount and user namespaces (Linux's /proc; a value the
    system does not give is left out). A job whose credentials differ from the worker's is refused, so
    that a process that gave up privileges never has its work done with the worker's. (Its CPU affinity
    and cgroup are not compared: they decide where and how fast the work runs, never what it may read
    or what it computes, and a SLURM group job's members run in other cgroups than its worker by design.)"""
    out: dict = {"gid": os.getegid(), "groups": sorted(os.getgroups())}
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            out["privileges"] = [line.strip() for line in status if line.startswith(PRIVILEGE_LINES)]
    except OSError:
        pass
    for name in NAMESPACES:
        try:
            out[f"ns_{name}"] = os.readlink(f"/proc/self/ns/{name}")
        except OSError:
            pass
    return out


def private_socket(path: str) -> bool:
    """Whether ``path`` is a socket of this user in a folder of this user that no one else may enter
    or write (so no other user can have put it there)."""
    if not owned_private_folder(os.path.dirname(path) or "."):
        return False
    try:
        sock = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISSOCK(sock.st_mode) and sock.st_uid == os.geteuid()


def peer_uid(conn: socket.socket) -> int | None:
    """The effective user id of the process at the other end of a Unix socket (for a listening socket's
    client: of the process that called listen; for an accepted connection: of the one that connected);
    None where the system does not say (SO_PEERCRED is Linux's), which no check accepts."""
    try:
        credentials = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except (AttributeError, OSError):
        return None
    _pid, uid, _gid = struct.unpack("3i", credentials)
    return uid


def _wait_for_child(sock: socket.socket, pid: int) -> int:
    """The child's exit status; the signals this process gets are passed on to the child."""

    def pass_on(signum, _stack_frame):
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass

    for signum in PASSED_SIGNALS:
        signal.signal(signum, pass_on)
    try:
        reply = read_frame(sock)
    except OSError:
        reply = None
    if reply is None or "exit" not in reply:
        print(
            f"allanflow: the worker's process {pid} running this job ended without an exit status "
            "(killed by a signal?)",
            file=sys.stderr,
        )
        return 1
    return int(reply["exit"])


def frame(message: dict) -> bytes:
    body = json.dumps(message).encode()
    return struct.pack("!I", len(body)) + body


def read_frame(sock: socket.socket) -> dict | None:
    """One length-prefixed JSON message, or None at the end of the stream."""
    head = read_exactly(sock, 4)
    if head is None:
        return None
    body = read_exactly(sock, struct.unpack("!I", head)[0])
    return None if body is None else json.loads(body)


def read_exactly(sock: socket.socket, n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        try:
            chunk = sock.recv(n - len(data))
        except InterruptedError:
            continue
        if not chunk:
            return None
        data += chunk
    return data


def owned_private_folder(path: str) -> bool:
    """Whether ``path`` is a real folder (no symbolic link) of this user that no other user may enter."""
    try:
        info = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISDIR(info.st_mode) and info.st_uid == os.geteuid() and not info.st_mode & 0o077
