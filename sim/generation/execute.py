"""Execute a :class:`~sim.generation.plan.Plan`: skip finished frames, make the rest in this process
(:func:`_run_serial`: a thread pool encodes and writes while the next chunk is cast) or on Ray
workers (:mod:`sim.distributed`, which rebuild the plan with :func:`build_plan`), and finish the
dataset. Either way this process is the one writer (:class:`~sim.io.dataset.DatasetWriter`)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from .frames import _prepare, encode_workers, run_chunk
from .plan import Plan
from .plan_generate import _plan_generate
from .plan_placerec import _plan_placerec


def build_plan(recipe: tuple[str, dict]) -> Plan:
    """The plan a :attr:`Plan.recipe` describes (what a Ray worker calls)."""
    kind, kw = recipe
    if kind == "generate":
        return _plan_generate(**kw)
    if kind == "placerec":
        return _plan_placerec(**kw)
    raise ValueError(f"unknown plan kind {kind!r}")



def _run_serial(plan: Plan, chunks: list[list[int]], write: Callable[[int, dict, dict], None]) -> None:
    """Make ``chunks`` in this process; ``write(n, record, files)`` runs in the encoding threads,
    which overlap casting/rendering of the next chunk."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = plan.jobs
    left: dict[int, int] = {}  # frames still to do per context: free its caster/renderers after the last
    for c in chunks:
        left[id(jobs[c[0]].ctx)] = left.get(id(jobs[c[0]].ctx), 0) + len(c)
    workers = encode_workers()
    limit = 2 * max(workers, plan.batch)
    pool = ThreadPoolExecutor(workers, thread_name_prefix="simgen-write")  # encoding + writing overlap the next batch
    pending: list = []
    from .prefetch import Prefetch
    ahead = Prefetch(plan, chunks)  # the next randomized scene's set-up beside these frames (SIMGEN_SETUP)
    from .pose_prefetch import PosePrefetch
    poses = PosePrefetch(plan, chunks, _prepare)  # random mode: the next chunk's poses sampled beside this chunk

    def encode_write(fn, plan: Plan, n: int, j: int, raw: dict) -> None:
        write(n, *fn(plan, n, j, raw))

    def submit(fn, plan: Plan, n: int, j: int, raw: dict):
        if j == 0:  # bound the frames waiting to be encoded
            while len(pending) > limit:
                pending.pop(0).result()
        f = pool.submit(encode_write, fn, plan, n, j, raw)
        pending.append(f)
        return f

    try:
        for chunk in chunks:
            ctx = jobs[chunk[0]].ctx
            ahead.start(ctx)
            poses.start(chunk)
            run_chunk(plan, chunk, submit)
            left[id(ctx)] -= len(chunk)
            if left[id(ctx)] == 0 and ctx is not jobs[-1].ctx:
                ctx.close()  # a finished traversal: free its BVH and GL context
        for f in pending:
            f.result()
    finally:
        poses.close()
        ahead.close()
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True)



def _execute(plan: Plan, out, *, overwrite: bool, progress: bool, workers: int = 1, ray_address: str | None = None,
             gpus_per_worker: float = 0.0) -> Path:
    """Write every job's frame (skipping finished ones) and finish the dataset: in this process,
    or on Ray workers (:mod:`sim.distributed`) as :func:`_check_workers` (called before the plan
    was built) decided. Either way this process is the one writer."""
    from ..io.dataset import DatasetWriter

    use_ray = workers > 1 or ray_address is not None or gpus_per_worker > 0  # checked by _check_workers
    _check_disk(plan, out, overwrite)
    header = plan.header
    cfg = dict(header["config"])
    cfg.pop("frames", None)
    writer = DatasetWriter(out, header, fingerprint_of={**header, "config": cfg}, overwrite=overwrite,
                           frames=len(plan.jobs))  # takes the writer lock on out (sim.io.outdir)
    try:
        return _write_jobs(plan, writer, out, progress, use_ray, workers, ray_address, gpus_per_worker)
    finally:
        writer.close()



def _check_disk(plan: Plan, out, overwrite: bool) -> None:
    """Refuse (before anything is written) a run whose frames still to write cannot fit the free
    disk space even by the lower estimate of :func:`sim.budget.check_disk` (frame folders already in
    ``out`` count as written: a resume)."""
    from ..budget import check_disk

    if not plan.jobs:
        return
    frames = Path(out) / "frames"
    done = 0 if overwrite or not frames.is_dir() else sum(1 for p in frames.iterdir() if p.is_dir())
    check_disk(plan.jobs[0].ctx.rig, len(plan.jobs) - done, out)


def _write_jobs(plan: Plan, writer, out, progress: bool, use_ray: bool, workers, ray_address,
                gpus_per_worker) -> Path:
    jobs = plan.jobs
    records: list[dict | None] = [None] * len(jobs)
    todo = []
    for n, job in enumerate(jobs):
        key = {"sequence": job.ctx.name, "sequence_index": job.seq_index}
        rec = writer.existing(job.frame, key)
        if rec is not None:
            records[n] = rec
        else:
            todo.append(n)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="generating", unit="frame")

    def write(n: int, rec: dict, files: dict[str, bytes]) -> None:
        if records[n] is not None:  # pragma: no cover  (a bug, never a user error)
            raise RuntimeError(f"frame {jobs[n].frame} would be written twice")
        records[n] = writer.write_frame(jobs[n].frame, rec, files)
        if bar is not None:
            bar.update(1)

    chunks = plan.chunks(todo)
    try:
        if use_ray:
            from ..distributed import run_distributed
            run_distributed(plan, chunks, write, workers=int(workers), address=ray_address,
                            gpus_per_worker=float(gpus_per_worker),
                            runtime={"build_plan": build_plan, "encode_workers": encode_workers, "run_chunk": run_chunk})
        else:
            _run_serial(plan, chunks, write)
    finally:
        if bar is not None:
            bar.close()
        plan.close()
    writer.finish(len(jobs), stats=plan.finish(records))
    return Path(out)



def _write_scenario(plan: Plan, out) -> None:
    """The resolved scenario of a run, beside its dataset (``scenario.yaml``)."""
    sc = (plan.recipe[1] if plan.recipe else {}).get("scenario")
    if sc is not None:
        from ..io.atomic import atomic_write_bytes
        atomic_write_bytes(Path(out) / "scenario.yaml", sc.yaml_text().encode("utf-8"))

