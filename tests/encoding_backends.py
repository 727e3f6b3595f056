"""The numba kernels of an encoding against its PyTorch path, for the encodings' tests (importable: conftest puts
tests/ on sys.path)."""

from __future__ import annotations

import torch


def features_and_grads_of_both_backends(enc, x: torch.Tensor, grad_out: torch.Tensor):
    """``[(features, table gradients)]`` of ``enc`` (a GridEncoding or VMEncoding) at ``x``, first with its
    kernels (``backend = "auto"``), then with the PyTorch path; a table without a gradient gives zeros."""
    results = []
    for backend in ("auto", "torch"):
        enc.backend = backend
        for t in enc.tables:
            t.grad = None
        out = enc(x)
        (out * grad_out).sum().backward()
        grads = [torch.zeros_like(t) if t.grad is None else t.grad.clone() for t in enc.tables]
        results.append((out.detach(), grads))
    enc.backend = "auto"
    return results
