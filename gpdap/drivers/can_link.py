"""What the OS says about a CAN interface: present, up, bitrate, controller state (Linux SocketCAN).

Read from ``/sys/class/net`` and ``ip -details -json link show``; nothing here opens a socket.
Used by ``PiperArm.connect`` (to name the likely cause of a failure) and by ``gpdap doctor``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

SYS_NET = Path("/sys/class/net")
ARPHRD_CAN = 280
PIPER_BITRATE = 1_000_000


@dataclass(frozen=True, kw_only=True)
class LinkInfo:
    """One network interface as the kernel reports it; ``bitrate``/``state`` are None when unknown
    (virtual CAN has neither)."""

    name: str
    exists: bool
    is_can: bool = False
    up: bool = False
    bitrate: int | None = None
    state: str | None = None  # ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE, BUS-OFF, STOPPED
    kind: str | None = None  # "can", "vcan", ...

    def bring_up_hint(self, bitrate: int = PIPER_BITRATE) -> str:
        if self.kind == "vcan":
            return f"sudo ip link set {self.name} up"
        return f"sudo ip link set {self.name} down; sudo ip link set {self.name} type can bitrate {bitrate}; sudo ip link set {self.name} up"


def can_interfaces() -> list[str]:
    """Names of the CAN network interfaces present (``can0``, ``vcan0``, ...)."""
    out = []
    if SYS_NET.is_dir():
        for p in sorted(SYS_NET.iterdir()):
            try:
                if int((p / "type").read_text().strip()) == ARPHRD_CAN:
                    out.append(p.name)
            except (OSError, ValueError):
                continue
    return out


def link_info(name: str) -> LinkInfo:
    p = SYS_NET / name
    if not p.exists():
        return LinkInfo(name=name, exists=False)
    try:
        is_can = int((p / "type").read_text().strip()) == ARPHRD_CAN
        up = bool(int((p / "flags").read_text().strip(), 16) & 0x1)
    except (OSError, ValueError):
        is_can, up = False, False
    bitrate = state = kind = None
    if shutil.which("ip"):
        try:
            res = subprocess.run(["ip", "-details", "-json", "link", "show", name], capture_output=True, text=True,
                                 timeout=2.0, check=False)
            info = (json.loads(res.stdout or "[]") or [{}])[0].get("linkinfo", {})
            kind = info.get("info_kind")
            data = info.get("info_data", {}) or {}
            bitrate = (data.get("bittiming") or {}).get("bitrate")
            state = data.get("state")
        except (OSError, ValueError, subprocess.SubprocessError):
            pass
    return LinkInfo(name=name, exists=True, is_can=is_can, up=up, bitrate=bitrate, state=state, kind=kind)


__all__ = ["LinkInfo", "can_interfaces", "link_info", "PIPER_BITRATE"]
