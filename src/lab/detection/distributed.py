"""Multi-process training: N processes through ``torch.distributed``, gloo on a CPU, NCCL on GPUs.

:func:`launch` runs ``main_func(*args)`` in ``num_processes`` processes of one machine:

- on GPUs (CUDA present and ``num_processes`` <= the device count): Detectron-2's own
  ``detectron2.engine.launch`` (NCCL, one process per GPU);
- on a CPU: the same spawn as Detectron-2's, with the gloo backend (v0.6's ``launch`` asserts CUDA);
- under ``torchrun`` (``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK`` set, multi-node included): this process
  is one rank; the process group comes from the environment (NCCL with CUDA, else gloo).

In every case Detectron-2's ``comm`` (rank, world size, the per-machine group) is set up as its
``launch`` sets it, so the trainer, its ``TrainingSampler`` (one shared seed, shard = every
``world_size``-th index from ``rank``), ``DistributedDataParallel``, ``inference_on_dataset`` and
``comm.is_main_process()`` (the one writer) work unchanged. ``SOLVER.IMS_PER_BATCH`` stays the global
batch (Detectron-2 divides it by the world size).
"""

from __future__ import annotations

import logging
import os
from datetime import timedelta

__all__ = ["PROCESS_GROUP_TIMEOUT", "backend_for", "launch", "torchrun_env"]

#: how long a rank waits for the others (Detectron-2's default)
PROCESS_GROUP_TIMEOUT = timedelta(minutes=30)


def backend_for(device: str) -> str:
    """The ``torch.distributed`` backend for a model on ``device``: ``nccl`` on CUDA, else ``gloo``.

    >>> backend_for("cpu"), backend_for("cuda"), backend_for("cuda:1")
    ('gloo', 'nccl', 'nccl')
    """
    return "nccl" if str(device).startswith("cuda") else "gloo"


def torchrun_env(environ=None) -> dict | None:
    """``{"rank", "local_rank", "world_size", "local_world_size"}`` when this process was started by
    ``torchrun`` with more than one rank (its environment variables), else None.

    >>> torchrun_env({"RANK": "1", "LOCAL_RANK": "1", "WORLD_SIZE": "4", "LOCAL_WORLD_SIZE": "2"})
    {'rank': 1, 'local_rank': 1, 'world_size': 4, 'local_world_size': 2}
    >>> torchrun_env({}) is None, torchrun_env({"RANK": "0", "WORLD_SIZE": "1"}) is None
    (True, True)
    """
    env = os.environ if environ is None else environ
    if "RANK" not in env or int(env.get("WORLD_SIZE", "1")) <= 1:
        return None
    world = int(env["WORLD_SIZE"])
    return {"rank": int(env["RANK"]), "local_rank": int(env.get("LOCAL_RANK", env["RANK"])),
            "world_size": world, "local_world_size": int(env.get("LOCAL_WORLD_SIZE", world))}


def _setup_comm(*, rank: int, local_rank: int, world_size: int, local_world_size: int, backend: str,
                init_method: str, timeout=PROCESS_GROUP_TIMEOUT) -> None:
    """Join the process group and make Detectron-2's per-machine group, as ``detectron2.engine.launch`` does."""
    import torch
    import torch.distributed as dist
    from detectron2.utils import comm

    dist.init_process_group(backend=backend, init_method=init_method, world_size=world_size, rank=rank,
                            timeout=timeout)
    assert comm._LOCAL_PROCESS_GROUP is None
    for i in range(world_size // local_world_size):
        pg = dist.new_group(list(range(i * local_world_size, (i + 1) * local_world_size)))
        if i == rank // local_world_size:
            comm._LOCAL_PROCESS_GROUP = pg
    if backend == "nccl":
        torch.cuda.set_device(local_rank)
    else:
        _cpu_ddp()
    comm.synchronize()


def _cpu_ddp() -> None:
    """Detectron-2 v0.6's ``create_ddp_model`` passes ``device_ids=[local_rank]``, which
    ``DistributedDataParallel`` refuses for a CPU module: in a gloo process it gets ``device_ids=None``
    (this process only: each rank is its own process)."""
    from detectron2.engine import defaults

    original = defaults.create_ddp_model
    if getattr(original, "_lab_cpu", False):
        return

    def create_ddp_model(model, **kwargs):
        return original(model, **{"device_ids": None, **kwargs})

    create_ddp_model._lab_cpu = True
    defaults.create_ddp_model = create_ddp_model


def _cpu_threads(num_processes: int) -> None:
    """Share the cores: each of ``num_processes`` ranks gets cpu_count // num_processes intra-op threads
    (``STRAWBERRY.NUM_THREADS`` > 0, applied later by the worker, still wins)."""
    import torch

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // num_processes))


def _cpu_worker(local_rank, main_func, num_processes, init_method, args, timeout):
    _cpu_threads(num_processes)
    _setup_comm(rank=local_rank, local_rank=local_rank, world_size=num_processes, local_world_size=num_processes,
                backend="gloo", init_method=init_method, timeout=timeout)
    try:
        main_func(*args)
    finally:
        import torch.distributed as dist

        dist.destroy_process_group()


def launch(main_func, num_processes: int, *, device: str = "cpu", args: tuple = (), timeout=PROCESS_GROUP_TIMEOUT) -> None:
    """Run ``main_func(*args)`` as ``num_processes`` ranks on this machine (1: in this process), or as
    this process's rank under ``torchrun``. ``device``: the model's (``cfg.MODEL.DEVICE``); CUDA with
    enough GPUs goes through Detectron-2's ``launch`` (NCCL), a CPU through gloo."""
    import torch

    run = torchrun_env()
    if run is not None:  # torchrun started this process: it is one rank (single- or multi-node)
        import torch.distributed as dist

        if int(num_processes) not in (1, run["world_size"]):
            logging.getLogger(__name__).warning("torchrun started %d ranks; num_processes=%s is ignored",
                                                run["world_size"], num_processes)

        if not dist.is_initialized():
            backend = backend_for(device)
            if backend == "gloo":
                _cpu_threads(run["local_world_size"])
            _setup_comm(**run, backend=backend, init_method="env://", timeout=timeout)
        main_func(*args)
        return
    n = int(num_processes)
    if n < 1:
        raise ValueError(f"num_processes must be >= 1, got {n}")
    if n == 1:
        main_func(*args)
        return
    if backend_for(device) == "nccl":
        if torch.cuda.device_count() < n:
            raise ValueError(f"{n} processes on '{device}' need {n} GPUs, this machine has {torch.cuda.device_count()}")
        from detectron2.engine import launch as d2_launch

        d2_launch(main_func, n, dist_url="auto", args=args, timeout=timeout)
        return
    import torch.multiprocessing as mp
    from detectron2.engine.launch import _find_free_port

    init_method = f"tcp://127.0.0.1:{_find_free_port()}"
    logging.getLogger(__name__).info("%d gloo processes on the CPU (%s)", n, init_method)
    mp.spawn(_cpu_worker, nprocs=n, args=(main_func, n, init_method, args, timeout), daemon=False)
