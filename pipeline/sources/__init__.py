"""Dataset readers. `build_source(cfg)` picks one by `cfg["dataset"]["name"]`.

A reader outside this package plugs in with `dataset.source_class=package.module:ClassName`; the
class is built as `ClassName(cfg)` and must provide `name`, `list_scenes()` and `convert(ref)`.
"""
from __future__ import annotations

import importlib


def _kubric(cfg):
    from .kubric import KubricOptions, KubricSource

    ds = cfg["dataset"]
    return KubricSource(ds["root"], KubricOptions.from_config({**ds, "resolution": cfg["resolution"]}),
                        splits=ds.get("splits"))


def _movi_f(cfg):
    from .kubric import KubricOptions
    from .movi_f import MoviFSource

    ds = cfg["dataset"]
    return MoviFSource(ds["root"], KubricOptions.from_config({**ds, "resolution": cfg["resolution"]}),
                       config=ds.get("config", "512x512"), version=ds.get("version"), splits=ds.get("splits"))


SOURCES = {"kubric": _kubric, "movi_f": _movi_f}


def build_source(cfg: dict):
    ds = cfg["dataset"]
    if ds.get("source_class"):
        module, _, cls = ds["source_class"].partition(":")
        return getattr(importlib.import_module(module), cls)(cfg)
    try:
        factory = SOURCES[ds["name"]]
    except KeyError:
        raise ValueError(f"unknown dataset {ds['name']!r}; known: {sorted(SOURCES)}") from None
    if ds.get("root") is None:
        raise ValueError(f"dataset.root is not set for {ds['name']!r}")
    return factory(cfg)
