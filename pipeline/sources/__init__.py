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


def _window_options(cfg, **defaults):
    from ..windows import WindowOptions

    return WindowOptions.from_config({**cfg["dataset"], "resolution": cfg["resolution"]}, **defaults)


def _stereo4d(cfg):
    from .stereo4d import Stereo4DSource

    ds = cfg["dataset"]
    return Stereo4DSource(ds["root"], _window_options(cfg, min_valid_points=10000, alignment={"mode": "pose"}),
                          splits=ds.get("splits"), hfov_deg=ds.get("hfov_deg", 60.0),
                          default_split=ds.get("default_split", "train"))


def _pointodyssey(cfg):
    from .pointodyssey import PointOdysseySource

    ds = cfg["dataset"]
    return PointOdysseySource(ds["root"], _window_options(cfg), splits=ds.get("splits"),
                              skip_prefixes=ds.get("skip_prefixes", ()))


def _dynamic_replica(cfg):
    from .dynamic_replica import DynamicReplicaSource

    ds = cfg["dataset"]
    return DynamicReplicaSource(ds["root"], _window_options(cfg), splits=ds.get("splits"))


def _mcap(cfg):
    from .mcap import McapOptions, McapSource

    ds = cfg["dataset"]
    return McapSource(ds["root"], _window_options(cfg, alignment={"mode": "pose"}), McapOptions.from_config(ds),
                      splits=ds.get("splits"))


SOURCES = {"kubric": _kubric, "movi_f": _movi_f, "stereo4d": _stereo4d, "pointodyssey": _pointodyssey,
           "dynamic_replica": _dynamic_replica, "mcap": _mcap}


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
