"""Test hosts on this machine: Linux network namespaces on one bridge, each with a /dev/shm of its own.

``Lan(["base", "robots"])`` makes, for one test run,

* a namespace ``covh-<pid>-lan`` holding a bridge (the team's Wi-Fi access point, or switch),
* per host a namespace ``covh-<pid>-<host>`` whose ``eth0`` (a veth) is a port of that bridge, with the
  address ``10.213.18.<k>/24`` (a /24 that exists only inside these namespaces: no route, no link to
  the machine's own network, so no packet leaves them), ``lo`` up and a multicast route on ``eth0``,
* per host a persistent mount namespace (``unshare --mount=<file>``) with a tmpfs over ``/dev/shm``:
  Fast DDS' shared-memory segments of one host are invisible to the others, as on separate computers.

A process runs on a host under ``nsenter --net=... --mount=... --`` (:meth:`Host.prefix`), so the
processes of one host share its /dev/shm and its address. Links go down and up with
:meth:`Host.link`, loss is added with nftables (:meth:`Host.drop`), and :meth:`Host.counters` reads
the packets and bytes of ``eth0``. Everything is removed by :meth:`Lan.close` (a pytest finalizer), and
a run killed before that is swept by the next one: names carry the creating pid, and namespaces of
pids that are gone are deleted with the processes still in them (:func:`sweep`). Needs root (CI and
these machines have it); :func:`unavailable` says why not otherwise, for the skip message.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

PREFIX = "covh"                         # covh-<pid>-<host>
MOUNTS = Path("/run/covctl-hosts")      # persistent mount namespaces: <netns>.mnt
SUBNET = "10.213.18"                    # the test hosts' /24
IFNAME = "eth0"


class HostError(RuntimeError):
    """A namespace command failed (one line: the command and its stderr)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return _run(["ip", *args], check=check)


def _run(argv: Sequence[str], *, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise HostError(f"{' '.join(argv)}: {proc.stderr.strip() or proc.stdout.strip()} (exit {proc.returncode})")
    return proc


def unavailable() -> str | None:
    """Why test hosts cannot be made here (None when they can): root, ip, nsenter, unshare and netns."""
    for tool in ("ip", "nsenter", "unshare", "mount"):
        if shutil.which(tool) is None:
            return f"'{tool}' is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (run as root, as CI does)"
    probe = f"{PREFIX}-{os.getpid()}-probe"
    proc = _ip("netns", "add", probe, check=False)
    if proc.returncode != 0:
        return f"'ip netns add' refused: {proc.stderr.strip()}"
    try:
        veth = _ip("-n", probe, "link", "add", "vprobe0", "type", "veth", "peer", "name", "vprobe1", check=False)
        if veth.returncode != 0:
            return f"veth links refused: {veth.stderr.strip()}"
        br = _ip("-n", probe, "link", "add", "brprobe", "type", "bridge", check=False)
        if br.returncode != 0:
            return f"bridges refused: {br.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep() -> list[str]:
    """Delete the namespaces and mount files of test runs whose process is gone; return their names."""
    removed = []
    listed = _ip("netns", "list", check=False).stdout.split("\n")
    names = {ln.split()[0] for ln in listed if ln.strip()}
    if MOUNTS.is_dir():
        names |= {p.name[:-4] for p in MOUNTS.glob(f"{PREFIX}-*.mnt")}
    for name in sorted(names):
        parts = name.split("-")
        if len(parts) < 3 or parts[0] != PREFIX or not parts[1].isdigit() or _pid_alive(int(parts[1])):
            continue
        _remove(name)
        removed.append(name)
    return removed


def _remove(netns: str) -> None:
    if Path("/run/netns", netns).exists():       # processes a killed run left on this host, by their pids
        for pid in _ip("netns", "pids", netns, check=False).stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)
    mnt = MOUNTS / f"{netns}.mnt"
    if mnt.exists():
        _run(["umount", "-l", str(mnt)], check=False)
        with contextlib.suppress(OSError):
            mnt.unlink()
    if Path("/run/netns", netns).exists():
        _ip("netns", "del", netns, check=False)


def _private_mount_dir() -> None:
    """MOUNTS as a private mount point: a persistent mount namespace cannot be bound on a shared mount."""
    MOUNTS.mkdir(parents=True, exist_ok=True)
    mounted = _run(["findmnt", "-n", "-o", "PROPAGATION", str(MOUNTS)], check=False)
    if mounted.returncode != 0 or not mounted.stdout.strip():
        _run(["mount", "--bind", str(MOUNTS), str(MOUNTS)])
    _run(["mount", "--make-private", str(MOUNTS)])


def loss_rules(percent: float) -> str:
    """nftables rules that drop ``percent`` % of the packets in and out of ``eth0`` (table ``covloss``)."""
    n = int(round(percent))
    if not 0 < n < 100:
        raise ValueError(f"loss must be 1..99 %, got {percent}")
    return "\n".join([
        "table netdev covloss {",
        *[f"  chain {hook} {{ type filter hook {hook} device {IFNAME} priority 0; policy accept;"
          f" numgen random mod 100 < {n} counter drop; }}" for hook in ("ingress", "egress")],
        "}"])


def apply_loss(netns: str, percent: float) -> None:
    """Load :func:`loss_rules` in the network namespace ``netns`` (from any host: by ``ip netns exec``)."""
    proc = subprocess.run(["ip", "netns", "exec", netns, "nft", "-f", "-"], input=loss_rules(percent),
                          capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise HostError(f"nft in {netns}: {proc.stderr.strip()}")


@dataclass
class Host:
    """One test host: a network namespace with ``eth0`` on the LAN and a mount namespace of its own."""

    name: str
    netns: str
    address: str
    mount_file: Path
    creator: int = os.getpid()

    def prefix(self) -> list[str]:
        """argv prefix that runs a command on this host, in the current working directory.

        From any host too: a persistent mount namespace file is a mount point only in the mount namespace
        it was bound in (copies of it in a later namespace are empty files), so the command first enters
        the mount namespace of the process that made the LAN, by /proc.
        """
        return ["nsenter", f"--mount=/proc/{self.creator}/ns/mnt", "--",
                "nsenter", f"--net=/run/netns/{self.netns}", f"--mount={self.mount_file}", f"--wd={Path.cwd()}", "--"]

    def run(self, argv: Sequence[str], *, check: bool = True) -> subprocess.CompletedProcess[str]:
        """Run a command on this host and wait for it."""
        return _run([*self.prefix(), *argv], check=check)

    def link(self, up: bool) -> None:
        """Bring this host's ``eth0`` up or down (down: its side of the cable is pulled)."""
        _ip("-n", self.netns, "link", "set", IFNAME, "up" if up else "down")

    def counters(self) -> dict[str, int]:
        """Packets and bytes sent and received on ``eth0`` so far."""
        data = json.loads(_ip("-n", self.netns, "-j", "-s", "link", "show", IFNAME).stdout)[0]["stats64"]
        return {"tx_packets": data["tx"]["packets"], "tx_bytes": data["tx"]["bytes"],
                "rx_packets": data["rx"]["packets"], "rx_bytes": data["rx"]["bytes"]}

    def drop(self, percent: float) -> None:
        """Drop this share of the packets this host sends and receives on ``eth0`` (nftables ``numgen``);
        0 removes the rule."""
        self.run(["nft", "delete", "table", "netdev", "covloss"], check=False)
        if percent > 0:
            apply_loss(self.netns, percent)

    def shm_files(self) -> list[str]:
        """Names in this host's /dev/shm."""
        return sorted(self.run(["ls", "/dev/shm"]).stdout.split())


class Lan:
    """Test hosts on one bridge; a context manager, removed on exit (and by :func:`sweep` after a kill)."""

    def __init__(self, hosts: Sequence[str], *, shm_size: str = "512m") -> None:
        if len(set(hosts)) != len(hosts) or not hosts:
            raise ValueError(f"host names must be distinct and at least one, got {list(hosts)}")
        sweep()
        self.tag = f"{PREFIX}-{os.getpid()}-{os.urandom(2).hex()}"
        self.lan_ns = f"{self.tag}-lan"
        self.hosts: dict[str, Host] = {}
        self._made: list[str] = []
        try:
            _private_mount_dir()
            self._add_ns(self.lan_ns)
            _ip("-n", self.lan_ns, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.lan_ns, "link", "set", "br0", "up")
            for k, name in enumerate(hosts, start=1):      # every netns first: a mount namespace made later
                self.hosts[name] = self._add_host(name, k)   # sees them all (ip -n from inside a host)
            for host in self.hosts.values():
                self._private_shm(host, shm_size)
        except BaseException:
            self.close()
            raise

    def _add_ns(self, netns: str) -> None:
        _ip("netns", "add", netns)
        self._made.append(netns)
        _ip("-n", netns, "link", "set", "lo", "up")

    def _add_host(self, name: str, k: int) -> Host:
        netns = f"{self.tag}-{name}"
        self._add_ns(netns)
        port = f"p{k}"
        _ip("-n", self.lan_ns, "link", "add", port, "type", "veth", "peer", "name", IFNAME, "netns", netns)
        _ip("-n", self.lan_ns, "link", "set", port, "master", "br0")
        _ip("-n", self.lan_ns, "link", "set", port, "up")
        address = f"{SUBNET}.{k}"
        _ip("-n", netns, "addr", "add", f"{address}/24", "dev", IFNAME)
        _ip("-n", netns, "link", "set", IFNAME, "up")
        _ip("-n", netns, "route", "add", "224.0.0.0/4", "dev", IFNAME)   # DDS' default multicast discovery
        return Host(name=name, netns=netns, address=address, mount_file=MOUNTS / f"{netns}.mnt",
                    creator=os.getpid())

    @staticmethod
    def _private_shm(host: Host, shm_size: str) -> None:
        host.mount_file.touch()
        _run(["unshare", f"--mount={host.mount_file}", "--propagation", "private", "mount", "-t", "tmpfs",
              "-o", f"size={shm_size},mode=1777", "tmpfs", "/dev/shm"])

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def addresses(self) -> list[str]:
        return [h.address for h in self.hosts.values()]

    def close(self) -> None:
        """Remove every namespace and mount file of this LAN (idempotent)."""
        for netns in reversed(self._made):
            _remove(netns)
        self._made.clear()

    def __enter__(self) -> Lan:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
