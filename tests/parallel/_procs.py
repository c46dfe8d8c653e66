"""What a process tree holds, read from /proc (Linux): its descendants, whether they still run, and the TCP
sockets they listen on."""
from __future__ import annotations

import ipaddress
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

PROC = Path("/proc")


def _children() -> dict[int, list[int]]:
    """Parent pid -> child pids of every process now alive."""
    kids: dict[int, list[int]] = {}
    for d in PROC.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:  # gone meanwhile
            continue
        ppid = int(stat.rpartition(")")[2].split()[1])  # the command name may hold spaces and parentheses
        kids.setdefault(ppid, []).append(int(d.name))
    return kids


def descendants(pid: int) -> list[int]:
    """pid and every process below it, alive now (zombies included: they still hold a pid)."""
    kids, out, todo = _children(), [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return sorted(set(out))


def alive(pids) -> list[int]:
    """The pids of `pids` still running (not gone, not zombies)."""
    out = []
    for p in pids:
        try:
            state = (PROC / str(p) / "stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            continue
        if state not in ("Z", "X"):
            out.append(p)
    return out


def cmdline(pid: int) -> str:
    try:
        return (PROC / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"


@dataclass(frozen=True)
class Listener:
    pid: int
    process: str
    address: str
    port: int

    @property
    def loopback(self) -> bool:
        ip = ipaddress.ip_address(self.address)
        mapped = getattr(ip, "ipv4_mapped", None)  # ::ffff:127.0.0.1, a dual-stack socket bound to 127.0.0.1
        return (mapped or ip).is_loopback

    def line(self) -> str:
        return f"{self.address}:{self.port:<6} pid {self.pid:<7} {self.process}"


def _address(hex_ip: str) -> str:
    """An address of /proc/net/tcp{,6}: 32-bit words in host byte order."""
    raw = bytes.fromhex(hex_ip)
    if sys.byteorder == "little":
        raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return socket.inet_ntop(socket.AF_INET if len(raw) == 4 else socket.AF_INET6, raw)


def _listening_inodes(pid: int) -> dict[int, tuple[str, int]]:
    """Socket inode -> (address, port) of every TCP socket in LISTEN state in pid's network namespace."""
    out = {}
    for name in ("tcp", "tcp6"):
        try:
            lines = (PROC / str(pid) / "net" / name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] != "0A":  # TCP_LISTEN
                continue
            ip, port = f[1].split(":")
            out[int(f[9])] = (_address(ip), int(port, 16))
    return out


def listeners(pids) -> list[Listener]:
    """The TCP sockets in LISTEN state that the processes `pids` hold open, sorted by port."""
    out = set()
    for pid in pids:
        table = _listening_inodes(pid)
        try:
            fds = list((PROC / str(pid) / "fd").iterdir())
        except OSError:
            continue
        name = " ".join(cmdline(pid).split())[:90]
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inode = int(target[8:-1])
                if inode in table:
                    out.add(Listener(pid, name, *table[inode]))
    return sorted(out, key=lambda s: (s.port, s.address, s.pid))


def wait_gone(pids, timeout_s: float) -> tuple[list[int], float]:
    """Wait until none of `pids` runs (or `timeout_s` passed): (those still running, seconds waited)."""
    t0 = time.monotonic()
    while True:
        left = alive(pids)
        if not left or time.monotonic() - t0 > timeout_s:
            return left, time.monotonic() - t0
        time.sleep(0.1)


def wait_for(predicate, timeout_s: float, what: str, proc=None) -> None:
    """Poll `predicate` until true; AssertionError naming `what` after `timeout_s` or when `proc` has exited."""
    t0 = time.monotonic()
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the driver exited ({proc.returncode}) before {what}")
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.1)


def kill_all(pids) -> None:
    """SIGKILL what is left of `pids` (a failed test's cleanup: only processes the test started)."""
    for p in alive(pids):
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
