"""A diverging run stops at its first non-finite loss or gradient, before the optimiser steps on it.

:func:`check_step_finite` runs after the gradients are averaged and before ``optimizer.step()``: a NaN / inf
loss or gradient raises :class:`NonFiniteTraining`, so the weights of the last step stay finite and the
checkpoints on disk (written only at their cadence) are the run's last finite state. Under torchrun every
rank reaches the same answer (the flags are all-reduced), so all stop at the same step. The run folder's
writer refuses to save a state holding non-finite tensors (:func:`nonfinite_entries`) as a last guard.
"""

from __future__ import annotations

from typing import Any, Iterable

import torch

__all__ = ["NonFiniteTraining", "check_step_finite", "nonfinite_entries"]


class NonFiniteTraining(ValueError):
    """The loss or a gradient (or a state about to be saved) holds NaN / inf: the run diverged."""


def _all_finite(t: torch.Tensor) -> torch.Tensor:
    if t.is_sparse:
        t = t.coalesce().values()
    return torch.isfinite(t).all()


def _sum_finite(t: torch.Tensor) -> torch.Tensor:
    """Whether ``t``'s sum is finite: false when an element is NaN / inf (or the sum overflows, which only a
    diverging run reaches); one reduction pass, cheaper than an element-wise test over large gradients."""
    if t.is_sparse:
        t = t.coalesce().values()
    return torch.isfinite(t.sum(dtype=torch.float32))


def check_step_finite(loss: torch.Tensor, params: Iterable[torch.nn.Parameter], info: Any = None, *,
                      step: int, what: str, settings: str) -> None:
    """Raise :class:`NonFiniteTraining` when ``loss`` or a gradient of ``params`` is NaN / inf.

    ``info``: the run's :class:`~anerf.train.distributed.DistInfo` (every rank decides alike); ``what``:
    the loss' name; ``settings``: the config keys to lower (named in the message).
    """
    grads = [p.grad for p in params if p.grad is not None]
    loss_ok = _all_finite(loss.detach())
    flags = torch.stack([loss_ok, torch.stack([_sum_finite(g) for g in grads]).all() if grads else loss_ok])
    flags = flags.float()
    if info is not None and getattr(info, "enabled", False):
        from anerf.train import distributed as dd

        flags = dd.all_reduce_mean(flags, info)  # 1.0 only where every rank is finite
    loss_ok, grads_ok = (bool(v >= 1.0) for v in flags.tolist())
    if loss_ok and grads_ok:
        return
    bad = f"the {what}" if not loss_ok else f"a gradient of the {what}"
    raise NonFiniteTraining(f"training diverged at step {step + 1}: {bad} is not finite (NaN or inf); the step was "
                            "not applied and nothing non-finite was saved (checkpoints/latest.pt holds the last "
                            f"finite state at its cadence); lower {settings} and start again in a new --out")


def nonfinite_entries(state: Any, prefix: str = "") -> list[str]:
    """Dotted names of the floating-point tensors in ``state`` (nested dicts / lists) holding NaN / inf."""
    if isinstance(state, torch.Tensor):
        return [prefix or "<tensor>"] if state.is_floating_point() and not bool(_all_finite(state)) else []
    items = (state.items() if isinstance(state, dict) else enumerate(state) if isinstance(state, (list, tuple))
             else ())
    out: list[str] = []
    for key, value in items:
        out += nonfinite_entries(value, f"{prefix}.{key}" if prefix else str(key))
    return out
