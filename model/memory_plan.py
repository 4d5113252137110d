"""GPU memory of the project's own network, measured without a GPU and without weights.

The network (model.build_model, the real code) runs under torch's ``FakeTensorMode``: every
tensor has its shape, dtype and device but no storage, so a 1.1 B-parameter model at 300 frames
costs seconds of Python and no memory. ``LiveBytes`` (a dispatch-level tracker, see there why not
torch's MemTracker) follows every storage that would exist (parameters, gradients, optimizer
states, activations, backward temporaries) and keeps the peak, by category; the FLOP formulas
of ``torch.utils.flop_counter`` count the FLOPs of the same pass. ``measure`` also runs on real
tensors (``fake=False``), which is how the tests hold the fake numbers to a real CPU run of the
same code.

What a GPU run does that this does not see: the CUDA context, cuBLAS/cuDNN/flash-attention
workspaces, and the caching allocator's fragmentation (``headroom`` in conf/plan.yaml stands for
them); and bf16 autocast is CPU autocast here (same op classes: matmul/conv/linear/attention in
bf16, the rest in float32). Attention is CPU's fused flash kernel, which like the GPU's keeps no
tokens x tokens matrix.

``plan_inference`` sizes one forward pass (model.predict, train.evaluate); the training plan
(optimizer, DDP/FSDP, stages, time) is train/plan.py, built on ``measure``. Results are cached per
configuration under ``cache_dir()`` (keyed by the configuration and a hash of the code: model/*.py,
the training objective and optimizer, train/plan.py).
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import os
import weakref
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from common.cli import CONF_DIR, UsageError

GIB = 2 ** 30
PLAN_CONF = CONF_DIR / "plan.yaml"
MODEL_DIR = Path(__file__).resolve().parent


class DoesNotFit(UsageError):
    """A planned run needs more GPU memory than the GPU has (with the headroom)."""


@dataclasses.dataclass
class Measured:
    """Bytes at the peak of a pass, by category (LiveBytes), and the FLOPs the pass counted."""

    params: int
    grads: int
    optimizer: int
    activations: int  # made outside backward and the optimizer: forward activations, inputs, targets, losses
    temp: int         # backward temporaries (gradients of activations)
    buffers: int      # module buffers
    comm: int         # communication buffers: FSDP's gathered parameters and all-gather/reduce-scatter buffers, DDP's buckets
    peak: int
    flops: int


@dataclasses.dataclass
class InferencePlan:
    frames: int
    height: int
    width: int
    precision: str
    params_bytes: int
    buffers_bytes: int
    activations_bytes: int  # activations + inputs/outputs at the peak
    peak_bytes: int
    flops: int

    def describe(self) -> str:
        return (f"{self.frames} x {self.height} x {self.width} ({self.precision}): peak {self.peak_bytes / GIB:.1f} GiB "
                f"(weights {self.params_bytes / GIB:.1f}, activations {self.activations_bytes / GIB:.1f})")


def plan_settings() -> dict:
    """conf/plan.yaml as a plain dict (headroom, MFU, benchmark videos)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(PLAN_CONF), resolve=True)


def gpu_table() -> dict[str, dict]:
    """conf/gpus.yaml: name -> {memory_gib, bf16_tflops, label, source}."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(CONF_DIR / "gpus.yaml"), resolve=True)["gpus"]


def gpu_spec(name: str) -> dict:
    table = gpu_table()
    if name not in table:
        raise UsageError(f"unknown gpu {name!r}; choose from {', '.join(sorted(table))} (conf/gpus.yaml)")
    return {"name": name, **table[name]}


def device_memory_bytes(device) -> int | None:
    """Total memory of a CUDA torch device; None for the CPU (or any non-CUDA device)."""
    device = torch.device(device)
    if device.type != "cuda" or not torch.cuda.is_available():
        return None
    return int(torch.cuda.get_device_properties(device).total_memory)


def usable_bytes(memory_bytes: int, headroom: Mapping | None = None) -> int:
    """What a run may plan to use on a GPU of `memory_bytes`: less the CUDA context and workspaces
    (`context_gib`) and a fraction lost to the caching allocator's fragmentation."""
    h = headroom or plan_settings()["headroom"]
    return int((memory_bytes - float(h["context_gib"]) * GIB) * (1.0 - float(h["fragmentation"])))


def check_fits(peak_bytes: int, memory_bytes: int, what: str, setting: str | None = None,
               headroom: Mapping | None = None) -> None:
    """Raise DoesNotFit (a common.cli.UsageError: one `error:` line) when `peak_bytes` exceeds
    the usable part of `memory_bytes`; `setting` names the change that would fit."""
    usable = usable_bytes(memory_bytes, headroom)
    if peak_bytes <= usable:
        return
    fix = f"; {setting}" if setting else ""
    raise DoesNotFit(f"{what}: planned peak {size_text(peak_bytes)} per GPU does not fit this GPU's "
                     f"{size_text(memory_bytes)} ({size_text(max(usable, 0))} usable after the headroom of "
                     f"conf/plan.yaml){fix} (plan.check=false skips this check)")


def size_text(n: int) -> str:
    """Bytes as GiB with one decimal, or MiB below a tenth of a GiB (the tiny model's plans)."""
    return f"{n / GIB:.1f} GiB" if n >= GIB / 10 else f"{n / 2 ** 20:.1f} MiB"


def gpu_for(name: str | None, memory_gib: float | None = None) -> dict:
    """A row of conf/gpus.yaml, or the visible GPU; `memory_gib` replaces the memory (tests)."""
    if name:
        spec = gpu_spec(name)
    elif torch.cuda.is_available():
        props = torch.cuda.get_device_properties(torch.cuda.current_device())
        spec = {"name": props.name, "label": props.name, "memory_gib": props.total_memory / GIB, "bf16_tflops": None,
                "source": "torch.cuda.get_device_properties"}
    elif memory_gib is not None:
        spec = {"name": "given", "label": "a GPU", "memory_gib": float(memory_gib), "bf16_tflops": None,
                "source": "plan.memory_gib"}
    else:
        raise UsageError(f"no GPU is visible; pass gpu=<name> ({', '.join(sorted(gpu_table()))}, conf/gpus.yaml)")
    if memory_gib is not None:
        spec = {**spec, "memory_gib": float(memory_gib), "label": f"{spec['label']} (memory set to {memory_gib} GiB)"}
    return spec


def check_gpu(plan_cfg: Mapping, device) -> dict | None:
    """The GPU a command's `plan:` node (check, gpu, memory_gib) checks against: plan.gpu, else the
    visible one; None: no check (plan.check=false, or a CPU run with no GPU named)."""
    if not plan_cfg["check"]:
        return None
    if plan_cfg["gpu"] is None and plan_cfg["memory_gib"] is None and torch.device(device).type != "cuda":
        return None
    return gpu_for(plan_cfg["gpu"], plan_cfg["memory_gib"])


def fits(peak: int, gpu: dict, headroom: dict) -> bool:
    """Whether `peak` bytes fit a GPU row (memory_gib) with the headroom."""
    return peak <= usable_bytes(int(float(gpu["memory_gib"]) * GIB), headroom)


def larger_gpu_or_fewer_frames(peak: int, frames: int, headroom: dict, fewer: str = "windows") -> str:
    """The smallest GPU of conf/gpus.yaml that holds `peak`, else fewer frames (`fewer`: the
    command's way to get them)."""
    table = gpu_table()
    bigger = [n for n in sorted(table, key=lambda n: table[n]["memory_gib"]) if fits(peak, table[n], headroom)]
    return f"gpu={bigger[0]}" if bigger else f"fewer frames than {frames} ({fewer})"



# ---------------------------------------------------------------------------------- simulation


def build(model_cfg: Mapping | Any, fake_mode=None, device: str = "cpu"):
    """The project's network from `model_cfg`; under `fake_mode` (a FakeTensorMode) its tensors are
    fake: built on the meta device (no init runs: torch's trunc_normal_ init reads values) and
    materialised as fake storage-less tensors."""
    from . import build_model

    cfg = dict(model_cfg) if isinstance(model_cfg, Mapping) else model_cfg
    if fake_mode is None:
        return build_model(cfg).to(device)
    from torch._subclasses.fake_tensor import unset_fake_temporarily

    with unset_fake_temporarily(), torch.device("meta"):  # real meta tensors, whatever mode the caller is in
        model = build_model(cfg)
    with fake_mode:
        return model.to_empty(device=device)


@contextlib.contextmanager
def simulation(fake: bool = True):
    """A FakeTensorMode (or, with fake=False, nothing: real tensors) to build and run in."""
    if not fake:
        yield None
        return
    from torch._subclasses.fake_tensor import FakeTensorMode

    # Non-fake inputs are allowed: small real tensors (constants of the code) meet fake ones.
    with FakeTensorMode(allow_non_fake_inputs=True) as mode:
        yield mode


class LiveBytes:
    """A dispatch-level tracker of every storage alive, by weakref, with the peak by category.

    torch's MemTracker hooks every module (ModTracker) and, with non-reentrant activation
    checkpointing, the hooks it leaves on recomputed outputs keep them alive: its activations
    then grow from step to step (and its per-module peaks cost minutes for the giant). This
    tracker has no module hooks: a storage is counted from the op that creates it (or from the
    start, for what exists then) until it is freed or resized (FSDP frees and re-gathers its
    unsharded parameters by resizing their storage). Its category at the peak is, in this order:
    communication buffer (comm: a collective's gathered output or reduce-scatter input, FSDP's
    gathered parameters, DDP's buckets), one of the model's parameters (as it holds them at that
    moment or between steps: a DTensor's local shard under FSDP), their gradients or the model's
    buffers, else where it was created: in the optimizer's step (optimizer), in a backward pass
    (temp), otherwise activations (forward, losses, inputs). `comm_bytes`: communication buffers
    the simulation cannot create itself (DDP's buckets, train/parallel.py), alive throughout.
    """

    def __init__(self, model, comm_bytes: int = 0):
        self.model, self.comm_bytes = model, int(comm_bytes)
        self.live: dict[int, tuple[int, str]] = {}
        self.bytes = {"existing": 0, "activations": 0, "temp": 0, "optimizer": 0, "comm": 0}
        self.in_step = False
        self.ignoring = 0  # > 0: inside DTensor's sharding propagation (_outside_sharding_propagation)
        self.peak, self.at_peak, self.flops = 0, {}, 0
        self.handles = []
        # each module's own parameter and buffer dicts, read at every new peak (model.parameters()
        # walks the module tree each time); FSDP swaps entries in these same dicts
        self.param_dicts = [m._parameters for m in model.modules()]
        self.buffer_dicts = [m._buffers for m in model.modules()]
        self.held = list(model.parameters())
        for t in [*self.held, *model.buffers()]:
            self.add(t, "existing")

    def watch(self, optimizer) -> None:
        """What `optimizer.step()` creates is optimizer state (or its temporaries)."""
        self.handles += [optimizer.register_step_pre_hook(lambda *a: self._step(True)),
                         optimizer.register_step_post_hook(lambda *a: self._step(False))]

    def hold(self) -> None:
        """The model's parameters as it holds them now (between steps), counted as parameters
        also while a wrapper swaps them out (FSDP runs a group on its gathered parameters)."""
        self.held = list(self.model.parameters())

    def _step(self, inside: bool) -> None:
        self.in_step = inside

    def category(self) -> str:
        if self.in_step:
            return "optimizer"
        return "temp" if torch._C._current_graph_task_id() != -1 else "activations"

    def add(self, t: torch.Tensor, cat: str | None = None) -> None:
        st = _storage(t)
        key = st._cdata
        if key in self.live:
            return
        size, cat = int(st.nbytes()), cat or self.category()
        self.live[key] = (size, cat)
        self.bytes[cat] += size
        weakref.finalize(st, self.free, key)

    def comm(self, t: torch.Tensor) -> None:
        """`t`'s storage is a communication buffer from now on."""
        self.add(t)
        key = _key(t)
        size, cat = self.live[key]
        if cat != "comm":
            self.bytes[cat] -= size
            self.bytes["comm"] += size
            self.live[key] = (size, "comm")

    def resized(self, st: torch.UntypedStorage) -> None:
        key = st._cdata
        if key not in self.live:
            self.live[key] = (0, self.category())
            weakref.finalize(st, self.free, key)
        size, cat = self.live[key]
        self.bytes[cat] += int(st.nbytes()) - size
        self.live[key] = (int(st.nbytes()), cat)
        self.update_peak()

    def free(self, key: int) -> None:
        size, cat = self.live.pop(key, (0, None))
        if cat is not None:
            self.bytes[cat] -= size

    def total(self) -> int:
        return sum(self.bytes.values()) + self.comm_bytes

    def update_peak(self) -> None:
        total = self.total()
        if total <= self.peak:
            return
        owned: dict[int, str] = {}
        # the parameters as the model holds them now and between steps (FSDP swaps a group's
        # shards out for its gathered parameters while it runs: the shards are still parameters)
        for p in itertools.chain(self.held, *(d.values() for d in self.param_dicts)):
            if p is not None:
                owned[_key(p)] = "params"
                if p.grad is not None:
                    owned[_key(p.grad)] = "grads"
        for b in itertools.chain.from_iterable(d.values() for d in self.buffer_dicts):
            if b is not None:
                owned[_key(b)] = "buffers"
        by_cat = {**dict.fromkeys(("params", "grads", "buffers"), 0), **self.bytes}
        by_cat["comm"] += self.comm_bytes
        for key, owner in owned.items():
            if key in self.live and self.live[key][1] != "comm":  # a gathered parameter stays a buffer
                size, cat = self.live[key]
                by_cat[cat] -= size
                by_cat[owner] += size
        by_cat["activations"] += by_cat.pop("existing")  # what the model held at the start and no longer does
        self.peak, self.at_peak = total, by_cat

    def close(self) -> None:
        for h in self.handles:
            h.remove()


def _storage(t: torch.Tensor) -> torch.UntypedStorage:
    """The storage behind `t`: a DTensor (FSDP's sharded parameters, their gradients and AdamW
    states) is a wrapper without storage of its own; its local shard (`_local_tensor`, what
    to_local() returns a view of, read without dispatching an op) has one."""
    local = getattr(t, "_local_tensor", None)
    return (t if local is None else local).untyped_storage()


def _key(t: torch.Tensor) -> int:
    return _storage(t)._cdata


# Collectives and the tensor argument each fills with gathered data or reads to reduce: those
# storages are communication buffers (FSDP2's all-gather output and reduce-scatter input, DDP's
# buckets it all-reduces). FSDP2 copies its all-gather output into each parameter's unsharded
# storage with its own op, fsdp::split_with_sizes_copy (out=): the gathered parameters.
_COMM_ARGUMENT = {"c10d::_allgather_base_": 0, "c10d::allgather_": 0, "c10d::allgather_into_tensor_coalesced_": 0,
                  "c10d::_reduce_scatter_base_": 1, "c10d::reduce_scatter_": 1,
                  "c10d::reduce_scatter_tensor_coalesced_": 1, "c10d::allreduce_": 0,
                  "c10d::allreduce_coalesced_": 0, "fsdp::split_with_sizes_copy": "out"}


@contextlib.contextmanager
def _resizes_to(tracker: LiveBytes):
    """Storage.resize_ reported to `tracker`: FSDP2 frees and re-allocates its unsharded
    parameters that way, which no dispatch mode sees (torch's MemTracker patches it likewise)."""
    resize = torch.UntypedStorage.resize_

    def resize_(st, size):
        out = resize(st, size)
        tracker.resized(st)
        return out

    torch.UntypedStorage.resize_ = resize_
    try:
        yield
    finally:
        torch.UntypedStorage.resize_ = resize


@contextlib.contextmanager
def _outside_sharding_propagation(tracker: LiveBytes):
    """DTensor finds an op's output placement by running the op once on whole-size fake tensors
    (ShardingPropagator._propagate_tensor_meta_non_cached; under the simulation's FakeTensorMode
    when there is one, else a fresh one): no memory of the run, so `tracker` ignores those ops."""
    try:
        from torch.distributed.tensor._sharding_prop import ShardingPropagator
    except ImportError:  # a torch without DTensor: nothing to ignore
        yield
        return
    propagate = ShardingPropagator._propagate_tensor_meta_non_cached

    def ignored(self, *args, **kwargs):
        tracker.ignoring += 1
        try:
            return propagate(self, *args, **kwargs)
        finally:
            tracker.ignoring -= 1

    ShardingPropagator._propagate_tensor_meta_non_cached = ignored
    try:
        yield
    finally:
        ShardingPropagator._propagate_tensor_meta_non_cached = propagate


def _tracking_mode(tracker: LiveBytes):
    """A dispatch mode: each op's new storages to `tracker`, its FLOPs (torch's FLOP formulas,
    torch.utils.flop_counter) to `tracker.flops`. Not FlopCounterMode itself: its module tracker
    hooks keep checkpoint-recomputed outputs alive, as MemTracker's do."""
    from torch.utils._python_dispatch import TorchDispatchMode, is_traceable_wrapper_subclass_type
    from torch.utils._pytree import tree_flatten
    from torch.utils.flop_counter import flop_registry

    class Track(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if any(is_traceable_wrapper_subclass_type(t) for t in types):
                # A DTensor op: DTensor runs it as ops on local shards, which come back here
                return NotImplemented
            if tracker.ignoring:
                return func(*args, **kwargs)
            count = flop_registry.get(func._overloadpacket)
            if count is None and func.namespace == "aten" and torch._C._dispatch_has_kernel_for_dispatch_key(
                    func.name(), "CompositeImplicitAutograd"):
                # A composite op reaching the mode (aten.linear in inference mode): its parts are
                # counted, as FlopCounterMode counts them
                with self:
                    out = func.decompose(*args, **kwargs)
                if out is not NotImplemented:
                    return out
            out = func(*args, **kwargs)
            if count is not None:
                tracker.flops += int(count(*args, **kwargs, out_val=out))
            for t in tree_flatten(out)[0]:
                if isinstance(t, torch.Tensor) and t.layout == torch.strided:
                    tracker.add(t)
            where = _COMM_ARGUMENT.get(func.name(), "output" if func.namespace == "_c10d_functional" else None)
            if where is not None:
                buffers = out if where == "output" else kwargs.get(where) if isinstance(where, str) else args[where]
                for t in tree_flatten(buffers)[0]:
                    if isinstance(t, torch.Tensor) and t.layout == torch.strided:
                        tracker.comm(t)
            tracker.update_peak()
            return out

    return Track()


def measure(run: Callable[[LiveBytes], None], model, mode=None, comm_bytes: int = 0) -> Measured:
    """Run `run(tracker)` under the LiveBytes tracker (the model's parameters and buffers counted
    from the start; `run` calls `tracker.watch(optimizer)` once it builds one) and a FLOP counter;
    the peak by category. `mode`: the FakeTensorMode the model was built in (None: real tensors).
    `comm_bytes`: communication buffers alive throughout that the run does not create (LiveBytes)."""
    tracker = LiveBytes(model, comm_bytes)
    ctx = mode if mode is not None else contextlib.nullcontext()
    try:
        with ctx, _resizes_to(tracker), _outside_sharding_propagation(tracker), _tracking_mode(tracker):
            run(tracker)
    finally:
        tracker.close()
    b = tracker.at_peak
    return Measured(**{k: b.get(k, 0) for k in ("params", "grads", "optimizer", "activations", "temp", "buffers", "comm")},
                    peak=tracker.peak, flops=tracker.flops)


def precision(model_cfg) -> str:
    """What a forward pass of this model (its ModelConfig) runs in on a GPU: bf16 under the model's
    own autocast regions (``bf16_autocast``), else fp32; the plans' ``precision``."""
    return "bf16" if model_cfg.bf16_autocast else "fp32"


def emulate_gpu_autocast(model, precision: str) -> None:
    """bf16: the model's GPU autocast regions (trunk, motion encoder) in bf16 also off CUDA, so the
    simulation on CPU tensors has the GPU run's dtypes; fp32: no autocast."""
    if precision not in ("bf16", "fp32"):
        raise UsageError(f"precision={precision!r}; choose bf16 or fp32")
    model.cfg.bf16_autocast = precision == "bf16"
    model.autocast_off_cuda = precision == "bf16"


def inference_pass(model_cfg: Mapping, frames: int, height: int, width: int, precision: str,
                   fake: bool = True, device: str = "cpu") -> Measured:
    """One forward pass of `frames` x `height` x `width` in inference mode, as model.predict runs it
    (`device`: where a real run, fake=False, happens)."""
    with simulation(fake) as mode:
        model = build(model_cfg, mode, device)
        model.eval()
        emulate_gpu_autocast(model, precision)

        def run(_tracker):
            with torch.inference_mode():
                images = torch.zeros(1, frames, 3, height, width, device=device)
                model(images)

        return measure(run, model, mode)


def plan_inference(model_cfg: Mapping, frames: int, height: int, width: int, precision: str) -> InferencePlan:
    """Planned peak of one forward pass of a clip (cached per configuration)."""
    p = int(dict(model_cfg)["patch_size"])
    if height % p or width % p or min(frames, height, width) < 1:
        raise UsageError(f"frames={frames} height={height} width={width}: need positive sizes, height and width "
                         f"multiples of the patch size {p}")
    key = {"kind": "infer", "model": dict(model_cfg), "frames": frames, "height": height, "width": width,
           "precision": precision}

    def compute() -> dict:
        m = inference_pass(model_cfg, frames, height, width, precision)
        return dataclasses.asdict(InferencePlan(frames, height, width, precision, m.params, m.buffers,
                                                m.activations + m.temp, m.peak, m.flops))

    return InferencePlan(**cached(key, compute))


def check_inference(plan_cfg: dict, device, model_cfg, frames: int, height: int, width: int, precision: str,
                    what: str, fewer: str = "windows") -> None:
    """model.predict / train.evaluate: the forward pass of the largest video must fit (`fewer`: how
    the command runs on fewer frames, for the message when no GPU of conf/gpus.yaml holds it)."""
    gpu = check_gpu(plan_cfg, device)
    if gpu is None:
        return
    cfg = model_cfg.to_dict() if hasattr(model_cfg, "to_dict") else dict(model_cfg)
    p = plan_inference(cfg, frames, height, width, precision)
    headroom = plan_settings()["headroom"]
    check_fits(p.peak_bytes, int(float(gpu["memory_gib"]) * GIB), f"{what} {frames}x{height}x{width}",
                  larger_gpu_or_fewer_frames(p.peak_bytes, frames, headroom, fewer), headroom)




# ---------------------------------------------------------------------------------- cache


def cache_dir() -> Path:
    """Where plans are cached: $SM4RT_PLAN_CACHE, else ~/.cache/sm4rt/plan."""
    return Path(os.environ.get("SM4RT_PLAN_CACHE") or Path.home() / ".cache" / "sm4rt" / "plan")


def code_version() -> str:
    """A hash of the code a plan runs (model/ and the training objective), so an edit re-plans."""
    h = hashlib.sha256(torch.__version__.encode())
    train = MODEL_DIR.parent / "train"
    for path in sorted(MODEL_DIR.glob("*.py")) + [train / n for n in ("losses.py", "objective.py", "optim.py", "parallel.py", "plan.py")]:
        if path.exists():
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cached(key: Mapping, compute: Callable[[], dict]) -> dict:
    """`compute()` (a JSON-able dict), stored under the hash of `key` and the code version."""
    text = json.dumps({"key": key, "code": code_version()}, sort_keys=True, default=str)
    path = cache_dir() / f"{hashlib.sha256(text.encode()).hexdigest()[:24]}.json"
    if path.exists():
        try:
            return json.loads(path.read_text())["value"]
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache file is planned again and rewritten
    value = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"key": json.loads(text), "value": value}, indent=1, default=str))
        tmp.replace(path)
    except OSError:
        pass  # a read-only home: the plan still stands, it is just not kept
    return value
