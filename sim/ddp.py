"""torch.distributed for simgen's trainers (segmentation, place recognition).

Both trainers run unchanged as one process, or under ``torchrun --nproc_per_node K`` (one
process per GPU with NCCL, or K CPU processes with gloo): :func:`init_distributed` reads
torchrun's ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` and joins the process group.

The scheme (the same in both trainers): every rank draws the *same global batch* from the same
seeded sampler, and takes its contiguous share (:meth:`DistContext.shard`); the model is wrapped in
DistributedDataParallel with synchronised batch norm, and each loss is written so that the
all-reduced gradient equals the gradient of the single-process loss on the global batch (the
place-recognition loss gathers the embeddings of all ranks with autograd, since its pairs and
triplets span the batch; the segmentation loss is a pixel sum divided by the global pixel count).
So K processes on a global batch of B give the weights one process gives on B (to float
tolerance), with dropout as the exception: each rank draws its own dropout masks. Only rank 0
writes checkpoints, logs and metrics.

Sweeps spread whole runs instead (:func:`run_spread`): one run per process, GPUs round-robin.

Keep NVLink multicast off on shared multi-GPU hosts: ``NCCL_NVLS_ENABLE=0`` is set here unless the
environment already says otherwise.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

__all__ = ["DistContext", "init_distributed", "world_from_env", "wrap_model", "unwrap", "cpu_sync_batchnorm_class",
           "sweep_seeds", "spread_devices", "run_spread",
           "convert_cpu_sync_batchnorm"]


def world_from_env() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's variables; (0, 1, 0) when absent."""
    def _int(name: str, default: int) -> int:
        v = os.environ.get(name)
        if v in (None, ""):
            return default
        try:
            return int(v)
        except ValueError:
            raise ConfigError(None, name, f"expected an integer, got '{v}'") from None
    world = _int("WORLD_SIZE", 1)
    rank = _int("RANK", 0)
    local = _int("LOCAL_RANK", rank)
    if world < 1 or not 0 <= rank < world:
        raise ConfigError(None, "RANK", f"rank {rank} outside a world of {world}")
    return rank, world, local


@dataclass
class DistContext:
    """This process's place in the job (a single process: rank 0 of 1)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def shard(self, n: int, what: str = "batch") -> slice:
        """This rank's contiguous share of ``n`` items (``n`` must divide evenly)."""
        if n % self.world:
            raise ConfigError(None, what, f"a global {what} of {n} does not split evenly over {self.world} processes")
        k = n // self.world
        return slice(self.rank * k, (self.rank + 1) * k)

    def barrier(self) -> None:
        if self.enabled:
            import torch.distributed as dist
            dist.barrier()

    def all_reduce_sum(self, t):
        """Sum of a tensor over ranks (in place; returned)."""
        if self.enabled:
            import torch.distributed as dist
            dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t

    def gather_cat(self, t):
        """Every rank's ``t`` (equal shapes) concatenated in rank order along dim 0, with autograd:
        the backward pass sums each rank's gradient into the rank that owns the slice."""
        if not self.enabled:
            return t
        import torch
        return torch.cat(_autograd_all_gather(t.contiguous()), 0)

    def broadcast_object(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank."""
        if not self.enabled:
            return obj
        import torch.distributed as dist
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def all_gather_object(self, obj: Any) -> list:
        """Every rank's picklable ``obj``, in rank order (one process: ``[obj]``)."""
        if not self.enabled:
            return [obj]
        import torch.distributed as dist
        box = [None] * self.world
        dist.all_gather_object(box, obj)
        return box

    def close(self) -> None:
        if self.enabled:
            import torch.distributed as dist
            if dist.is_initialized():
                dist.destroy_process_group()


def init_distributed(device: str | None = "auto") -> tuple[DistContext, Any]:
    """(context, torch.device) for this process. Under torchrun: join the process group (NCCL
    when the device is CUDA, else gloo; CUDA rank r uses ``cuda:LOCAL_RANK``). Otherwise a
    single-process context and None: the trainer picks its device as it always does."""
    rank, world, local = world_from_env()
    if world == 1:
        return DistContext(), None
    import torch
    import torch.distributed as dist

    want = device or "auto"
    cuda = (want == "auto" and torch.cuda.is_available()) or str(want).startswith("cuda")
    if str(want).startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(None, "--device", f"{want} requested but CUDA is not available")

    os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
    backend = "nccl" if cuda else "gloo"
    if cuda:
        if local >= torch.cuda.device_count():
            raise ConfigError(None, "LOCAL_RANK", f"local rank {local} but only {torch.cuda.device_count()} GPU(s)")
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
    if not dist.is_initialized():
        dist.init_process_group(backend, rank=rank, world_size=world,
                                **({"device_id": dev} if cuda else {}))
    return DistContext(rank, world, local, backend), dev


def _autograd_all_gather(t):
    import warnings

    import torch.distributed.nn.functional as dnf
    with warnings.catch_warnings():  # the replacement API is private (torch.distributed._functional_collectives)
        warnings.simplefilter("ignore", FutureWarning)
        return dnf.all_gather(t)


def _autograd_all_reduce(t):
    import warnings

    import torch.distributed.nn.functional as dnf
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return dnf.all_reduce(t)


_CPU_SYNC_BN = None


def cpu_sync_batchnorm_class():
    """``CpuSyncBatchNorm``: batch norm over the batch of all ranks for CPU (gloo) runs, where
    ``torch.nn.SyncBatchNorm`` refuses CPU tensors. Training mode: the per-channel sum and count,
    then the sum of squared deviations, are all-reduced (float64, with autograd), giving the global
    batch's mean and biased variance;
    running statistics use the unbiased variance, as BatchNorm does. Eval mode: plain BatchNorm."""
    global _CPU_SYNC_BN
    if _CPU_SYNC_BN is None:
        import torch

        class CpuSyncBatchNorm(torch.nn.modules.batchnorm._BatchNorm):
            def _check_input_dim(self, x):
                if x.dim() < 2:
                    raise ValueError(f"expected at least 2D input (got {x.dim()}D)")

            def forward(self, x):
                if not self.training or not (torch.distributed.is_available() and torch.distributed.is_initialized()):
                    return super().forward(x)
                dims = [0] + list(range(2, x.dim()))
                C = x.shape[1]
                shape = [1, C] + [1] * (x.dim() - 2)
                # two passes (mean, then squared deviations), in float64: E[x^2] - E[x]^2 in
                # float32 loses the gradient's accuracy to cancellation
                n_local = torch.tensor([x.numel() / C], dtype=torch.float64, device=x.device)
                s1 = _autograd_all_reduce(torch.cat([x.double().sum(dims), n_local]))
                n = s1[C]
                mean = s1[:C] / n
                var = _autograd_all_reduce(((x.double() - mean.reshape(shape)) ** 2).sum(dims)) / n
                if self.track_running_stats:
                    with torch.no_grad():
                        self.num_batches_tracked += 1
                        m = (1.0 / float(self.num_batches_tracked)) if self.momentum is None else self.momentum
                        unbiased = var.detach() * (n.detach() / (n.detach() - 1).clamp_min(1))
                        self.running_mean.mul_(1 - m).add_(m * mean.detach().to(self.running_mean.dtype))
                        self.running_var.mul_(1 - m).add_(m * unbiased.to(self.running_var.dtype))
                y = ((x.double() - mean.reshape(shape)) / torch.sqrt(var.reshape(shape) + self.eps)).to(x.dtype)
                if self.affine:
                    y = y * self.weight.reshape(shape) + self.bias.reshape(shape)
                return y

        _CPU_SYNC_BN = CpuSyncBatchNorm
    return _CPU_SYNC_BN


def convert_cpu_sync_batchnorm(module):
    """Replace every BatchNorm module by :func:`cpu_sync_batchnorm_class` sharing its parameters
    and buffers (so an optimiser built before still holds the same tensors)."""
    import torch

    cls = cpu_sync_batchnorm_class()
    if isinstance(module, torch.nn.modules.batchnorm._BatchNorm) and not isinstance(module, cls):
        new = cls(module.num_features, module.eps, module.momentum, module.affine, module.track_running_stats)
        if module.affine:
            new.weight, new.bias = module.weight, module.bias
        if module.track_running_stats:
            new.running_mean, new.running_var = module.running_mean, module.running_var
            new.num_batches_tracked = module.num_batches_tracked
        new.train(module.training)
        return new
    for name, child in module.named_children():
        module.add_module(name, convert_cpu_sync_batchnorm(child))
    return module


def wrap_model(model, ctx: DistContext, device):
    """``model`` itself (one process) or DDP around it with synchronised batch norm
    (``torch.nn.SyncBatchNorm`` on CUDA, :func:`cpu_sync_batchnorm_class` on CPU). The model's
    modules are converted in place; its Parameter objects stay the same."""
    if not ctx.enabled:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    if device.type == "cuda":
        import torch
        for name, child in model.named_children():  # in place: the caller's reference stays valid
            model.add_module(name, torch.nn.SyncBatchNorm.convert_sync_batchnorm(child))
        kw = {"device_ids": [device.index]}
    else:
        for name, child in model.named_children():
            model.add_module(name, convert_cpu_sync_batchnorm(child))
        kw = {}
    import inspect
    # sync BN keeps the buffers equal on every rank: no per-forward buffer broadcast
    sync = {"forward_sync_buffers": False} if "forward_sync_buffers" in inspect.signature(DDP).parameters \
        else {"broadcast_buffers": False}
    return DDP(model, **sync, **kw)


def unwrap(model):
    """The module inside a DDP wrapper (or ``model``)."""
    return getattr(model, "module", model)


def sweep_seeds(seeds, workers) -> list[int]:
    """A sweep's seeds (``N``: 0..N-1, or a list) after checking them and its ``workers`` count
    (one-line errors naming ``--seeds`` / ``--workers``)."""
    seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seeds:
        raise ConfigError(None, "--seeds", "expected at least one seed")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(None, "--workers", f"expected a positive integer, got {workers!r}")
    return seeds


def spread_devices(n: int, device: str | None = "auto") -> list[str]:
    """The device of each of ``n`` parallel jobs: CUDA GPUs round-robin when ``device`` is
    auto/cuda (or None) and GPUs exist, else ``device`` itself (``auto``: cpu)."""
    want = device or "auto"
    try:
        import torch
        n_gpu = torch.cuda.device_count() if want in ("auto", "cuda") else 0
    except ImportError:
        n_gpu = 0
    if n_gpu:
        return [f"cuda:{i % n_gpu}" for i in range(n)]
    return [want if want != "auto" else "cpu"] * n


def _spread_worker(args):
    run, job, device = args
    if device.startswith("cuda"):
        import torch
        torch.cuda.set_device(torch.device(device))
    return run(job, device)


def run_spread(run, jobs: list, *, workers: int = 1, device: str | None = "auto", on_done=None) -> list:
    """``run(job, device)`` for every job; returns the results (in completion order).

    ``workers == 1``: one after another in this process with ``device=None`` (the job's own
    settings). Otherwise in ``workers`` spawned processes, each job on a device of
    :func:`spread_devices` (one run per GPU at a time when there are as many workers as GPUs).
    ``run`` must be a module-level function (it is pickled); ``on_done(result)`` runs in this
    process after each job (e.g. to rewrite a results table)."""
    out = []
    if workers == 1:
        for job in jobs:
            out.append(run(job, None))
            if on_done is not None:
                on_done(out[-1])
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    devs = spread_devices(len(jobs), device)
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        for f in as_completed([ex.submit(_spread_worker, (run, j, d)) for j, d in zip(jobs, devs)]):
            out.append(f.result())
            if on_done is not None:
                on_done(out[-1])
    return out
