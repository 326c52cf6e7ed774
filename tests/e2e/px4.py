"""Start and stop the real PX4 SITL (and the Micro XRCE-DDS Agent) for end-to-end tests.

``Px4Sitl`` runs the binary named by ``HEXLINK_PX4_SITL`` (``../shared/px4/bin/px4``) with its
ROMFS (``etc/`` beside its ``bin/``) in a working directory of its own: PX4 runs its start-up
script's module commands as ``px4-<module>`` from the directory of the binary, which must be
writable links to it, so the binary is copied into ``WORKDIR/bin`` with those links made next
to it (the shipped tree is read-only and its links arrived as plain files). PX4 logs to
``WORKDIR/px4.log``; :meth:`Px4Sitl.wait_for` waits for a line there. PX4 does not stop on
SIGTERM while its start-up script waits for the simulator, so it is ended by PID with SIGKILL.

``XrceAgent`` runs ``HEXLINK_XRCE_AGENT`` (``../shared/px4/agent/bin/MicroXRCEAgent``) on UDP
with its ``lib/`` (re-linked in the working directory: the shipped library links are plain
files too) on ``LD_LIBRARY_PATH``; it needs Debian's Fast-DDS runtime (``libfastrtps2.9
libfastcdr1 libfoonathan-memory0.7.2 libtinyxml2-9``).

``Gcs`` is a small MAVLink 2 ground station on UDP (hexlink's codec, no mavutil): it greets
PX4's GCS port (18570 + instance) from an ephemeral port, PX4 answers there, and it keeps every
message with its arrival time.

Ports of instance n: simulator TCP 4560 + n (the physics listens, PX4 connects), MAVLink GCS
UDP 18570 + n, uXRCE-DDS client → agent UDP 8888 (namespace ``px4_n`` for n > 0).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Self

from hexlink.link.codec import Codec, dialect

ENV_SITL = "HEXLINK_PX4_SITL"
ENV_AGENT = "HEXLINK_XRCE_AGENT"
ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "patent-hex.toml"
FAST_DDS_LIBS = ("libfastrtps.so.2.9", "libfastcdr.so.1", "libfoonathan_memory-0.7.2.so", "libtinyxml2.so.9")


class Px4Unavailable(RuntimeError):
    """PX4 SITL (or the agent) is not configured or not usable; the message says why (a skip reason)."""


def _executable(env: str, what: str) -> Path:
    value = os.environ.get(env, "").strip()
    if not value:
        raise Px4Unavailable(f"{env} is not set (point it at {what})")
    path = Path(value)
    if not path.is_file():
        raise Px4Unavailable(f"{env}={value}: no such file")
    if not os.access(path, os.X_OK):
        raise Px4Unavailable(f"{env}={value}: not executable")
    return path


def find_px4() -> tuple[Path, Path]:
    """(px4 binary, its ROMFS etc/) from ``$HEXLINK_PX4_SITL``; Px4Unavailable if unusable."""
    binary = _executable(ENV_SITL, "PX4's SITL binary, e.g. ../shared/px4/bin/px4")
    etc = binary.resolve().parent.parent / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise Px4Unavailable(f"{ENV_SITL}={binary}: no ROMFS at {etc} (etc/init.d-posix/rcS)")
    return binary, etc


def link_library_dir(src: Path, dst: Path) -> Path:
    """``dst`` with a symbolic link per file of ``src``. A file that only holds the name of a
    sibling (a symbolic link flattened by a copy, as in the shipped ``agent/lib``) becomes a
    link to that sibling; any other file a link to itself in ``src``."""
    dst.mkdir(parents=True, exist_ok=True)
    names = {f.name for f in src.iterdir()}
    for f in src.iterdir():
        target = dst / f.name
        if target.exists() or target.is_symlink():
            continue
        content = f.read_bytes()[:256] if f.is_file() and f.stat().st_size < 256 else b""
        name = content.decode(errors="replace").strip()
        target.symlink_to(name if name in names and name != f.name else f.resolve())
    return dst


def find_agent() -> Path:
    """The MicroXRCEAgent binary from ``$HEXLINK_XRCE_AGENT``; Px4Unavailable if unusable or
    its Fast-DDS runtime libraries are missing."""
    import tempfile

    agent = _executable(ENV_AGENT, "the Micro XRCE-DDS Agent, e.g. ../shared/px4/agent/bin/MicroXRCEAgent")
    with tempfile.TemporaryDirectory() as tmp:
        lib = link_library_dir(agent.resolve().parent.parent / "lib", Path(tmp) / "lib")
        try:
            ldd = subprocess.run(
                ["ldd", str(agent)], check=False, capture_output=True, text=True, timeout=20,
                env=dict(os.environ, LD_LIBRARY_PATH=str(lib)),
            )  # fmt: skip
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise Px4Unavailable(f"{ENV_AGENT}: cannot check its libraries: {exc}") from None
    missing = [ln.split()[0] for ln in ldd.stdout.splitlines() if "not found" in ln]
    if missing or ldd.returncode != 0:
        raise Px4Unavailable(
            f"{ENV_AGENT}: missing runtime libraries {', '.join(missing) or ldd.stderr.strip()} "
            "(apt-get install libfastrtps2.9 libfastcdr1 libfoonathan-memory0.7.2 libtinyxml2-9)"
        )
    return agent


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(first: int = 0, last: int = 10) -> int:
    """A PX4 instance whose simulator TCP port and GCS UDP port are both free."""
    for n in range(first, last):
        if _port_free(4560 + n, socket.SOCK_STREAM) and _port_free(18570 + n, socket.SOCK_DGRAM):
            return n
    raise Px4Unavailable(f"no free PX4 SITL instance between {first} and {last - 1}")


def private_workdir(prefix: str) -> Path:
    """A fresh directory under the system temp dir for one PX4 run. Not pytest's ``tmp_path``:
    pytest keeps only its last few base temp dirs per user, and other pytest sessions on the
    same machine (parallel helpers) delete them, which would pull PX4's working directory out
    from under it. Removed by :class:`Px4Sitl` on stop unless ``HEXLINK_KEEP_PX4_DIR`` is set."""
    import tempfile

    return Path(tempfile.mkdtemp(prefix=f"hexlink-{prefix}-"))


class Px4Sitl:
    """PX4 SITL as a child process. Context manager: :meth:`start` on enter, SIGKILL on exit."""

    def __init__(
        self,
        workdir: Path,
        binary: Path,
        etc: Path,
        *,
        instance: int = 0,
        model: str = "none_iris",
        env: dict[str, str] | None = None,
        cleanup: bool = True,
    ):
        self.workdir = Path(workdir)
        self.cleanup = cleanup
        self._tail = ""
        self.binary = Path(binary)
        self.etc = Path(etc)
        self.instance = instance
        self.model = model
        self.extra_env = dict(env or {})
        self.proc: subprocess.Popen | None = None
        self.log_path = self.workdir / "px4.log"

    @property
    def sim_port(self) -> int:
        return 4560 + self.instance

    @property
    def gcs_port(self) -> int:
        return 18570 + self.instance

    @property
    def system_id(self) -> int:
        return 1 + self.instance

    def _prepare_bin(self) -> Path:
        bindir = self.workdir / "bin"
        bindir.mkdir(parents=True, exist_ok=True)
        exe = bindir / "px4"
        if not exe.exists():
            shutil.copy2(self.binary, exe)
            exe.chmod(0o755)
        for f in self.binary.parent.iterdir():
            name = f.name
            if not name.startswith("px4-"):
                continue
            target = bindir / name
            if target.exists() or target.is_symlink():
                continue
            if name.endswith(".sh"):
                shutil.copy2(f, target)
            else:
                target.symlink_to("px4")
        return exe

    def start(self) -> None:
        exe = self._prepare_bin()
        rootfs = self.workdir / "rootfs"
        rootfs.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PX4_SIM_MODEL=self.model, **self.extra_env)
        self._log = open(self.log_path, "wb")  # noqa: SIM115 — closed in stop()
        self.proc = subprocess.Popen(
            [str(exe), "-i", str(self.instance), "-d", "-w", str(rootfs), str(self.etc)],
            cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            env=env, start_new_session=True,
        )  # fmt: skip

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None
        if self.cleanup and not os.environ.get("HEXLINK_KEEP_PX4_DIR"):
            self._tail = self.log_text()[-20000:]
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def log_text(self) -> str:
        """PX4's console output so far (its tail after the working directory was removed)."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return self._tail

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """True once ``text`` appears in PX4's console output within ``timeout_s`` (wall)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log_text():
                return True
            if self.proc is not None and self.proc.poll() is not None:
                return text in self.log_text()
            time.sleep(0.1)
        return False


class XrceAgent:
    """The Micro XRCE-DDS Agent on UDP (``udp4 -p PORT``) as a child process; killed on exit."""

    def __init__(self, agent: Path, workdir: Path, port: int = 8888):
        self.agent = Path(agent)
        self.workdir = Path(workdir)
        self.port = port
        self.proc: subprocess.Popen | None = None
        self.log_path = self.workdir / "agent.log"

    def __enter__(self) -> Self:
        lib = link_library_dir(self.agent.resolve().parent.parent / "lib", self.workdir / "agent-lib")
        env = dict(os.environ, LD_LIBRARY_PATH=f"{lib}:{os.environ.get('LD_LIBRARY_PATH', '')}".rstrip(":"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")  # closed in __exit__
        self.proc = subprocess.Popen(
            [str(self.agent), "udp4", "-p", str(self.port)], cwd=self.workdir, stdin=subprocess.DEVNULL,
            stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
        )  # fmt: skip
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()


@dataclass(frozen=True)
class Received:
    t_s: float  #: arrival, time.monotonic()
    msg: dialect.MAVLink_message


class Gcs:
    """A MAVLink 2 ground station (system 255, component 190) talking to PX4's GCS UDP port.

    A reader thread keeps every message (``messages``) and sends HEARTBEAT at 1 Hz of wall time.
    Context manager."""

    def __init__(self, px4_port: int, system_id: int = 255, component_id: int = 190):
        self.px4 = ("127.0.0.1", px4_port)
        self.codec = Codec(system_id, component_id)
        self.messages: deque[Received] = deque(maxlen=200_000)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sock: socket.socket | None = None

    def __enter__(self) -> Self:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self._thread = threading.Thread(target=self._run, name="px4-gcs", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        if self.sock is not None:
            self.sock.close()

    def send(self, msg: dialect.MAVLink_message) -> None:
        assert self.sock is not None
        self.sock.sendto(self.codec.encode(msg), self.px4)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self.send(
                    dialect.MAVLink_heartbeat_message(
                        dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
                    )
                )
                next_hb = now + 1.0
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            t = time.monotonic()
            msgs = self.codec.decode(data)
            with self._lock:
                self.messages.extend(Received(t, m) for m in msgs)

    def snapshot(self, since_s: float = 0.0) -> list[Received]:
        with self._lock:
            return [r for r in self.messages if r.t_s >= since_s]

    def wait(
        self, pred: Callable[[dialect.MAVLink_message], bool], timeout_s: float, since_s: float = 0.0
    ) -> dialect.MAVLink_message | None:
        """The first message (arrived at or after ``since_s``) for which ``pred`` holds, waiting up
        to ``timeout_s``; None if none came."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            msgs = self.snapshot(since_s)
            for r in msgs[seen:]:
                if pred(r.msg):
                    return r.msg
            seen = len(msgs)
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)

    def command_long(
        self, target_system: int, command: int, *params: float, timeout_s: float = 10.0
    ) -> dialect.MAVLink_message | None:
        """Send COMMAND_LONG to (target_system, 1); the COMMAND_ACK for it, or None."""
        p = list(params) + [0.0] * (7 - len(params))
        t0 = time.monotonic()
        self.send(dialect.MAVLink_command_long_message(target_system, 1, command, 0, *p))
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout_s, since_s=t0)
