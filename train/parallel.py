"""Data parallelism over the ranks, in one place: DDP (every rank holds the whole model) or FSDP2
(`torch.distributed.fsdp.fully_shard`: parameters, gradients and AdamW states sharded over the
ranks, each group of weights gathered only while it runs).

`wrap_model` is what the trainer and the memory planner (train/plan.py, on fake tensors under a
fake process group) call; `ddp_buckets` is how the planner sizes DDP's buckets, which cannot be
built on fake tensors; the rest are the few places
where the two differ: gradient sync during accumulation, the gradient norm, whether a model is
sharded, and its whole state dict for exports. Checkpoints of sharded models are in
train/checkpointing.py (torch.distributed.checkpoint).
"""
from __future__ import annotations

import contextlib

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel as DDP

PARALLEL = ("ddp", "fsdp")
# How wrap_model builds DDP, in one place: ddp_buckets models the buckets from the same values.
# DDP's defaults, written out: 25 MiB buckets (after a 1 MiB first one), gradients not bucket views.
DDP_OPTIONS = {"bucket_cap_mb": None, "gradient_as_bucket_view": False}


def fsdp_units(model: nn.Module) -> list[nn.Module]:
    """The submodules that get their own FSDP group (sharded, gathered just before they run and
    freed after), bottom-up; everything else belongs to the root's group.

    Every trunk block and motion-encoder block (about 28 M parameters each in the giant, 1.25 of
    its 1.38 G) and the camera head (19 M, called once). The DPT depth and base heads (50 M and
    31 M) stay in the root group: they run chunk by chunk (`predict` calls them once per chunk of
    frames), and as groups of their own each call would gather and reduce-scatter again."""
    return [*model.trunk.blocks, *model.motion_encoder.blocks, model.camera_head]


def _mesh(device: torch.device):
    from torch._subclasses.fake_tensor import unset_fake_temporarily
    from torch.distributed.device_mesh import init_device_mesh

    # The mesh's rank map is a real tensor that it reads (tolist), also when the memory planner
    # (train/plan.py) wraps a model under FakeTensorMode; outside that mode this changes nothing.
    with unset_fake_temporarily():
        return init_device_mesh(device.type, (dist.get_world_size(),))


def wrap_model(model: nn.Module, parallel: str, device: torch.device,
               find_unused_parameters: bool = False) -> nn.Module:
    """The module to call in training: `model` itself on one process; DDP around it (`ddp`); or
    `model` sharded in place (`fsdp`, it stays the same object, now an FSDPModule whose
    parameters are DTensor shards). Build the optimiser after this: FSDP replaces the parameters.

    Precision under FSDP: parameters are kept, gathered and reduced in fp32, and the model's own
    autocast regions (trunk and motion encoder in bf16 on CUDA when `trainer.bf16`, heads in
    fp32: model/sm4rt.py) decide the compute precision exactly as under DDP; so FSDP changes
    where the weights live, not the numbers. (A bf16 `param_dtype` would halve the gathers but
    also round the weights autocast keeps in fp32, the norms', changing the model's numerics.)"""
    if parallel not in PARALLEL:
        raise ValueError(f"trainer.parallel={parallel!r} is not one of {', '.join(PARALLEL)}")
    if not dist.is_initialized() or dist.get_world_size() == 1:
        return model
    if parallel == "ddp":
        return DDP(model, device_ids=[device.index] if device.type == "cuda" else None,
                   find_unused_parameters=find_unused_parameters, **DDP_OPTIONS)
    from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard

    mesh = _mesh(device)
    policy = MixedPrecisionPolicy(param_dtype=None, reduce_dtype=torch.float32)
    for unit in fsdp_units(model):
        fully_shard(unit, mesh=mesh, mp_policy=policy)
    fully_shard(model, mesh=mesh, mp_policy=policy)
    return model


def ddp_buckets(model: nn.Module, find_unused_parameters: bool = False) -> list[int]:
    """Bytes of each gradient bucket DDP's reducer allocates for `model` as `wrap_model` builds
    it (DDP_OPTIONS), without building DDP: its trainable parameters, in DDP's order, grouped by
    DDP's own assignment (torch.distributed._compute_bucket_assignment_by_size under the
    first-bucket and bucket_cap_mb limits DDP computes from those options). Each bucket is one
    flat buffer of its parameters' dtype alive as long as DDP is, so the sum is one copy of the
    trainable parameters; the limits only decide how it is split. With gradient_as_bucket_view
    off (DDP_OPTIONS) the .grad tensors stay separate: the buckets come on top of them.

    The memory planner (train/plan.py) needs this because DDP cannot be built on fake tensors:
    its constructor's _verify_params_across_processes reads the parameters' data in C++ (fails:
    "The tensor has a non-zero number of elements, but its data is not allocated yet"), and past
    that check the reducer's all-reduce on torch's fake process group returns a future without a
    tensor (INTERNAL ASSERT in c10d/comm.cpp: "expected the hook result is either a Tensor or a
    TensorList found None"). tests/test_plan.py holds the result to a real two-rank DDP."""
    from torch.nn.parallel.distributed import _BucketCapacityConfig

    seen, params = set(), []
    for module in model.modules():  # DDP's _build_params_for_reducer: module order, shared ones once
        for p in module.parameters(recurse=False):
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                params.append(p)
    if not params:
        return []
    config = _BucketCapacityConfig.create(DDP_OPTIONS["bucket_cap_mb"], None, use_python_reducer=False)
    limits, _ = config.compute_bucket_size_limits(static_graph=False, find_unused_parameters=find_unused_parameters)
    buckets, _ = dist._compute_bucket_assignment_by_size(params, limits, [False] * len(params))
    return [sum(params[i].numel() * params[i].element_size() for i in bucket) for bucket in buckets]


def is_sharded(model) -> bool:
    from torch.distributed.fsdp import FSDPModule

    return isinstance(model, FSDPModule)


def grad_sync(net: nn.Module, last: bool):
    """The context of one micro-batch's backward: DDP all-reduces on the last micro-batch only
    (`no_sync` before); FSDP reduce-scatters every micro-batch, so the gradients stay sharded
    (skipping the sync would keep a whole unsharded gradient per rank, what FSDP is for saving)."""
    if isinstance(net, DDP) and not last:
        return net.no_sync()
    return contextlib.nullcontext()


def clip_grad_norm(params, max_norm: float) -> torch.Tensor:
    """torch's clip_grad_norm_ (the global norm over every rank's shard under FSDP), as a plain
    tensor: under FSDP torch returns a replicated DTensor."""
    norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
    return norm.full_tensor() if hasattr(norm, "full_tensor") else norm


def full_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """The model's whole, unsharded state dict on the CPU: for a sharded model a collective that
    every rank calls, and only rank 0 gets the tensors (the others an empty dict)."""
    if not is_sharded(model):
        return model.state_dict()
    from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

    return get_model_state_dict(model, options=StateDictOptions(full_state_dict=True, cpu_offload=True))
