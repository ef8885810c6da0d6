"""The machine a benchmark ran on (CPU model, GPUs, library versions) and its memory use."""
from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np


def cpu_model() -> str:
    """CPU model name (``lscpu``, then /proc/cpuinfo, then :func:`platform.processor`)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine_info() -> dict[str, Any]:
    """Description of this machine and the library versions; ``summary`` is one line."""
    import warp as wp

    from ..collision import cuda_device_names
    info: dict[str, Any] = {"cpu": cpu_model(), "cores": os.cpu_count() or 0,
                            "platform": platform.platform(), "python": platform.python_version(),
                            "numpy": np.__version__, "warp": getattr(wp, "__version__", "?")}
    try:
        import casadi
        info["casadi"] = casadi.__version__
    except ImportError:  # pragma: no cover - the planner needs it
        info["casadi"] = None
    info["gpus"] = cuda_device_names()
    try:
        info["load_avg"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        info["load_avg"] = None
    gpu = ", ".join(info["gpus"]) if info["gpus"] else "no CUDA GPU"
    info["summary"] = f"{info['cpu']} ({info['cores']} cores); {gpu}"
    return info


def gpu_memory_used_mb(device: str) -> float | None:
    """Device-wide used memory of a CUDA device (total - free, all processes), MiB."""
    try:
        import warp as wp
        d = wp.get_device(device)
        return float(d.total_memory - d.free_memory) / 2**20
    except Exception:  # noqa: BLE001 - informative only
        return None


class PeakMemory:
    """Peak resident set size of this process, resettable per run where Linux allows it.

    Linux: writing ``5`` to ``/proc/self/clear_refs`` resets ``VmHWM`` (the peak), which is then
    read from ``/proc/self/status``. Elsewhere: psutil's current RSS, else ``ru_maxrss`` (a
    process-lifetime peak). :attr:`source` names what was used.
    """

    def __init__(self) -> None:
        self.source = "VmHWM" if self._read_hwm() is not None else (
            "psutil.rss" if self._psutil() is not None else "ru_maxrss")

    @staticmethod
    def _read_hwm() -> float | None:
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
        except (OSError, ValueError, IndexError):
            return None
        return None

    @staticmethod
    def _psutil():
        try:
            import psutil
            return psutil.Process()
        except Exception:  # noqa: BLE001 - psutil is optional
            return None

    def reset(self) -> bool:
        """Start a new peak (Linux only); returns whether the reset worked."""
        try:
            Path("/proc/self/clear_refs").write_text("5")
            return True
        except OSError:
            return False

    def peak_mb(self) -> float:
        """Peak (or, with psutil only, current) RSS in MiB."""
        hwm = self._read_hwm()
        if hwm is not None:
            return hwm
        proc = self._psutil()
        if proc is not None:
            return float(proc.memory_info().rss) / 2**20
        import resource
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return float(rss) / (2**20 if sys.platform == "darwin" else 1024.0)
