"""What `train.amp` means on this machine: "auto" is bf16 autocast where the hardware multiplies bf16 natively.

On a CPU without AMX or AVX512-BF16, bf16 matmuls and convolutions are emulated and a training step is ~1.6x
slower than in fp32 (2x on the camera track); with AMX the same step is ~1.3x faster than fp32.
"""

from __future__ import annotations

from pathlib import Path

import torch

from fiptr.config import AMPS

_NATIVE_BF16_FLAGS = {"amx_bf16", "avx512_bf16"}


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The CPU's feature flags (Linux); empty where /proc/cpuinfo is not there."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    return {flag for line in text.splitlines() if line.startswith("flags") for flag in line.split(":", 1)[1].split()}


def uses_bf16(amp: str, device: torch.device | str) -> bool:
    """Whether a run with `train.amp = amp` autocasts to bf16 on `device`."""
    if amp not in AMPS:
        raise ValueError(f"train.amp must be one of {', '.join(AMPS)}, got {amp!r}")
    if amp != "auto":
        return amp == "bf16"
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and bool(cpu_flags() & _NATIVE_BF16_FLAGS)
