"""Random draws from a ``torch.Generator`` that may live on another device than the result.

Training keeps its generators on the CPU (their states go into checkpoints and are the same on
every machine), while the tensors may live on a GPU. ``torch.rand(..., generator=g,
device="cuda")`` refuses a CPU generator, so every seeded draw of the package goes through
these functions: draw on the generator's device, then move. Without a generator they draw on
the target device directly. On the CPU the result is bit-identical to the plain call.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["rand", "randn", "randint", "randperm"]

Device = torch.device | str | None


def _devices(generator: torch.Generator | None, device: Device) -> tuple[torch.device, torch.device]:
    target = torch.device(device) if device is not None else (
        generator.device if generator is not None else torch.device("cpu"))
    source = generator.device if generator is not None else target
    return source, target


def _shape(shape: Sequence[int] | int) -> tuple[int, ...]:
    return (int(shape),) if isinstance(shape, int) else tuple(int(s) for s in shape)


def rand(shape: Sequence[int] | int, generator: torch.Generator | None = None, device: Device = None,
         dtype: torch.dtype | None = None) -> torch.Tensor:
    """Uniform ``[0, 1)`` of ``shape`` on ``device`` (default: the generator's, else CPU)."""
    source, target = _devices(generator, device)
    return torch.rand(_shape(shape), generator=generator, device=source, dtype=dtype).to(target)


def randn(shape: Sequence[int] | int, generator: torch.Generator | None = None, device: Device = None,
          dtype: torch.dtype | None = None) -> torch.Tensor:
    """Standard normal of ``shape`` on ``device``."""
    source, target = _devices(generator, device)
    return torch.randn(_shape(shape), generator=generator, device=source, dtype=dtype).to(target)


def randint(low: int, high: int, shape: Sequence[int] | int, generator: torch.Generator | None = None,
            device: Device = None) -> torch.Tensor:
    """Integers in ``[low, high)`` (int64) of ``shape`` on ``device``."""
    source, target = _devices(generator, device)
    return torch.randint(int(low), int(high), _shape(shape), generator=generator, device=source).to(target)


def randperm(n: int, generator: torch.Generator | None = None, device: Device = None) -> torch.Tensor:
    """A random permutation of ``0 .. n-1`` (int64) on ``device``."""
    source, target = _devices(generator, device)
    return torch.randperm(int(n), generator=generator, device=source).to(target)
