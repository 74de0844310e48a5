"""Brute-force batch-norm statistics shared by the precise-BN and AdaBN tests
(tests/test_placerec_core.py, tests/test_placerec_mix.py)."""
from __future__ import annotations

import copy

import numpy as np
import torch

BN_BUFFERS = ("running_mean", "running_var", "num_batches_tracked")


def bn_input_stats(model, forward) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per BatchNorm2d of ``model`` (module order): the float64 per-channel mean and unbiased
    variance of its input during one train-mode ``forward(net)`` of a copy ``net`` of the model (a
    train-mode forward moves the running statistics; train mode normalises by batch statistics, so
    the inputs do not depend on the running ones)."""
    net = copy.deepcopy(model)
    bns = [b for b in net.modules() if isinstance(b, torch.nn.BatchNorm2d)]
    seen = {}
    hooks = [b.register_forward_hook(lambda mod, inp, out, k=k: seen.__setitem__(k, inp[0].detach().double()))
             for k, b in enumerate(bns)]
    try:
        with torch.no_grad():
            forward(net.train())
    finally:
        for h in hooks:
            h.remove()
    out = []
    for k in range(len(bns)):
        x = seen[k].transpose(0, 1).reshape(seen[k].shape[1], -1)
        out.append((x.mean(1).numpy(), x.var(1, unbiased=True).numpy()))
    return out


def assert_bn_stats(model, ref, rtol: float = 1e-4, atol: float = 1e-6) -> None:
    """Every BatchNorm2d's running mean / var of ``model`` equals ``ref`` (as from
    :func:`bn_input_stats`; at least 4 layers)."""
    names = [n for n, b in model.named_modules() if isinstance(b, torch.nn.BatchNorm2d)]
    assert len(names) == len(ref) >= 4
    sd = model.state_dict()
    for k, n in enumerate(names):
        np.testing.assert_allclose(sd[f"{n}.running_mean"].double().numpy(), ref[k][0], rtol=rtol, atol=atol)
        np.testing.assert_allclose(sd[f"{n}.running_var"].double().numpy(), ref[k][1], rtol=rtol, atol=atol)


def assert_same_weights_but_bn_stats(a, b) -> None:
    """``a`` and ``b`` hold the same tensors, the batch-norm buffers aside (the same training)."""
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) if torch.is_tensor(sa[k]) else sa[k] == sb[k]
                                          for k in sa if not k.endswith(BN_BUFFERS))
