"""Dataset readers. `build_source(cfg)` builds the one `cfg["dataset"]["name"]` names;
`build_source("kubric", root=...)` builds one on its own, with the settings conf/ gives it.

Every reader is a `"module:Class"` string: the built-in ones in `READERS`, one of your own with
`dataset.source_class=package.module:ClassName`; both are built by `build_reader`. A class must
provide `name`, `list_scenes()` and `convert(ref)`, and is built one of two ways:

* its constructor is typed, `(root, options: <X>Options, ..., *, setting, ...)`: each
  parameter annotated with a class that has `from_config` (KubricOptions, WindowOptions,
  StaticOptions, McapOptions, RecordingOptions, RosbagOptions) is built from the dataset section
  (with `resolution` merged in), every other parameter is the `dataset.<parameter>` of the same
  name. Values live in conf/dataset/<name>.yaml and conf/preprocess.yaml only: the built-in
  readers' options and constructors declare no defaults, so a setting the YAML lacks is a
  ConfigError naming the key and the file, and so is a dataset key that no part reads;
* otherwise (no options parameter): `ClassName(cfg)` with the whole job config, which it reads itself.
"""
from __future__ import annotations

import importlib
import inspect
import typing

from common.cli import ConfigError

READERS = {
    "kubric": "pipeline.sources.kubric:KubricSource",
    "movi_f": "pipeline.sources.movi_f:MoviFSource",
    "stereo4d": "pipeline.sources.stereo4d:Stereo4DSource",
    "pointodyssey": "pipeline.sources.pointodyssey:PointOdysseySource",
    "dynamic_replica": "pipeline.sources.dynamic_replica:DynamicReplicaSource",
    "mcap": "pipeline.sources.mcap:McapSource",
    "rosbag": "pipeline.sources.rosbag:RosbagSource",
    "vkitti2": "pipeline.sources.vkitti2:VKitti2Source",
    "scannetpp": "pipeline.sources.scannetpp:ScanNetppSource",
    "arkitscenes": "pipeline.sources.arkitscenes:ARKitScenesSource",
    "hypersim": "pipeline.sources.hypersim:HypersimSource",
    "waymo": "pipeline.sources.waymo:WaymoSource",
}

# Keys of the dataset section that the job reads, not the reader (the built-in sample, the plug-in).
JOB_KEYS = frozenset({"name", "source_class", "sample", "builtin_sample", "sample_dir"})

# Settings that were replaced: the message says what to use instead.
REMOVED_KEYS = {
    # a seconds tolerance rejected 60 fps videos or kept stale poses
    "max_time_offset_s": "dataset.max_time_offset_s is gone: use dataset.pose_sync=interpolate|nearest and "
                         "dataset.pose_tolerance_frames (frame periods, nearest only)",
    "collections": "dataset.collections is now dataset.streams (ScanNet++: dslr, iphone)",
}


def build_source(cfg: dict | str, root=None, **dataset):
    """The reader of a job config (`cfg["dataset"]["name"]`), or, for a reader on its own,
    `build_source("kubric", root="/data/kubric", **dataset_keys)`: its settings come from
    conf/dataset/<name>.yaml and conf/preprocess.yaml (`resolution`), their one place, as
    `python -m pipeline.preprocess dataset=<name> dataset.root=<root>` would set them."""
    if isinstance(cfg, str):
        cfg = job_config(cfg, root, **dataset)
    elif root is not None or dataset:
        raise TypeError("build_source(cfg): root and dataset keys go with a dataset name, not a job config")
    ds = cfg["dataset"]
    if ds.get("source_class"):
        return build_reader(ds["source_class"], cfg)
    try:
        spec = READERS[ds["name"]]
    except KeyError:
        raise ValueError(f"unknown dataset {ds['name']!r}; known: {sorted(READERS)}") from None
    if ds.get("root") is None:
        raise ValueError(f"dataset.root is not set for {ds['name']!r}")
    return build_reader(spec, cfg)


def job_config(name: str, root=None, *, job: dict | None = None, **dataset) -> dict:
    """conf/preprocess.yaml with conf/dataset/<name>.yaml as its `dataset` and `root` and the
    `dataset` keys on top: the plain job config of `pipeline.preprocess dataset=<name>`. `job`:
    job-level settings merged on top key by key, as command-line overrides would be
    (``job={"num_workers": 4, "shard": {"max_samples": 1}}``)."""
    from omegaconf import OmegaConf

    from common.cli import CONF_DIR

    path = CONF_DIR / "dataset" / f"{name}.yaml"
    if not path.exists():
        raise ValueError(f"unknown dataset {name!r}; known: {sorted(READERS)}")
    base = OmegaConf.load(CONF_DIR / "preprocess.yaml")
    for key in ("defaults", "hydra"):
        base.pop(key, None)
    base.dataset = OmegaConf.merge(OmegaConf.load(path), {"root": None if root is None else str(root), **dataset})
    if job:
        OmegaConf.set_struct(base, True)  # a misspelt job key is an error, not a new setting
        base = OmegaConf.merge(base, job)
    return OmegaConf.to_container(base, resolve=True)


def reader_class(spec: str) -> type:
    """The class a `"package.module:ClassName"` string names."""
    module, sep, name = spec.partition(":")
    if not (module and sep and name):
        raise ValueError(f"a reader is given as 'package.module:ClassName', got {spec!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except AttributeError:
        raise ValueError(f"{module} has no reader class {name!r}") from None


def build_reader(spec: str, cfg: dict):
    """The reader `spec` names, built from the job config (see the module docstring)."""
    cls = reader_class(spec)
    options = option_parameters(cls)
    if not options:
        return cls(cfg)  # the plug-in contract: the class reads the whole job config itself
    ds = cfg["dataset"]
    gone = sorted(REMOVED_KEYS.keys() & ds.keys())
    if gone:
        raise ConfigError(REMOVED_KEYS[gone[0]])
    where = yaml_name(ds.get("name"))
    params = inspect.signature(cls).parameters.values()
    valid = set(JOB_KEYS).union(*(config_keys(options[p.name]) if p.name in options else {p.name} for p in params))
    unknown = sorted(set(ds) - valid)  # first: a misspelt key is unknown before its right spelling is missing
    if unknown:
        raise ConfigError(f"unknown key{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join('dataset.' + k for k in unknown)} for dataset {ds.get('name')!r} "
                          f"({spec}, {where}); valid keys: {', '.join(sorted(valid))}")
    section = {**ds, "resolution": cfg["resolution"]}
    args = {}
    for p in params:
        if p.name in options:
            args[p.name] = options[p.name].from_config(section, where)
        elif p.name in ds:
            args[p.name] = ds[p.name]
        elif p.default is inspect.Parameter.empty:
            raise ConfigError(f"{where}: missing key dataset.{p.name} ({spec} needs it; set it in the YAML)")
    return cls(**args)


def yaml_name(name) -> str:
    """Where a dataset's settings live, for error messages: conf/dataset/<name>.yaml."""
    return f"conf/dataset/{name}.yaml"


def option_parameters(cls: type) -> dict[str, type]:
    """The constructor parameters annotated with an options class (one with `from_config`)."""
    try:
        hints = typing.get_type_hints(cls.__init__)
    except (NameError, TypeError):  # annotations that do not resolve: not a typed reader
        return {}
    return {name: t for name, t in hints.items() if isinstance(t, type) and hasattr(t, "from_config")}


def config_keys(options: type) -> set[str]:
    """The dataset keys an options class's `from_config` reads."""
    from ..static_windows import StaticOptions
    from ..windows import WindowOptions, WindowPlan
    from .kubric import KubricOptions

    if issubclass(options, WindowOptions):
        return config_keys(WindowPlan) | WindowOptions.settings() | {"alignment"}
    if issubclass(options, WindowPlan):
        return options.settings() | {"window", "filters"}
    if issubclass(options, StaticOptions):
        return config_keys(WindowPlan) | {"consistency", "rigid_check"}
    if issubclass(options, KubricOptions):
        return {"alignment"}  # its fields are alignment.<name> (and resolution, outside the dataset)
    return set(options.config_keys())
