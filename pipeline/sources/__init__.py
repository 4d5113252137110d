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
                       config=ds.get("config"), version=ds.get("version"), splits=ds.get("splits"))


def _window_options(cfg, **defaults):
    from ..windows import WindowOptions

    return WindowOptions.from_config({**cfg["dataset"], "resolution": cfg["resolution"]}, **defaults)


def _stereo4d(cfg):
    from .stereo4d import Stereo4DSource

    ds = cfg["dataset"]
    return Stereo4DSource(ds["root"], _window_options(cfg, min_valid_points=10000, density_level="scene",
                                                          alignment={"mode": "pose"}),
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
    from .recording import RecordingOptions

    ds = cfg["dataset"]
    return McapSource(ds["root"], _window_options(cfg, alignment={"mode": "pose"}), McapOptions.from_config(ds),
                      splits=ds.get("splits"), recording=RecordingOptions.from_config(ds))


def _rosbag(cfg):
    from .recording import RecordingOptions
    from .rosbag import RosbagOptions, RosbagSource

    ds = cfg["dataset"]
    return RosbagSource(ds["root"], _window_options(cfg, alignment={"mode": "pose"}), RecordingOptions.from_config(ds),
                        RosbagOptions.from_config(ds), splits=ds.get("splits"))


def _static_options(cfg, **defaults):
    from ..static_windows import StaticOptions

    return StaticOptions.from_config({**cfg["dataset"], "resolution": cfg["resolution"]}, **defaults)


def _vkitti2(cfg):
    from .vkitti2 import VKitti2Source

    ds = cfg["dataset"]
    return VKitti2Source(ds["root"], _static_options(cfg), layout=ds.get("layout", "raw"),
                         split=ds.get("split", "train"), splits=ds.get("splits"), cameras=ds.get("cameras", (0, 1)),
                         variations=ds.get("variations"), rigid_motion=ds.get("rigid_motion", "auto"),
                         max_depth_m=ds.get("max_depth_m", 655.0))


def _scannetpp(cfg):
    from .scannetpp import ScanNetppSource

    ds = cfg["dataset"]
    return ScanNetppSource(ds["root"], _static_options(cfg), layout=ds.get("layout", "preprocessed"),
                           splits=ds.get("splits"), collections=ds.get("collections", ("dslr", "iphone")),
                           colmap_half_pixel=ds.get("colmap_half_pixel", True))


def _arkitscenes(cfg):
    from .arkitscenes import ARKitScenesSource

    ds = cfg["dataset"]
    if "max_time_offset_s" in ds:  # replaced: a seconds tolerance rejected 60 fps videos or kept stale poses
        raise ValueError("dataset.max_time_offset_s is gone: use dataset.pose_sync=interpolate|nearest and "
                         "dataset.pose_tolerance_frames (frame periods, nearest only)")
    return ARKitScenesSource(ds["root"], _static_options(cfg), layout=ds.get("layout", "raw"), splits=ds.get("splits"),
                             pose_sync=ds.get("pose_sync", "interpolate"),
                             pose_tolerance_frames=ds.get("pose_tolerance_frames", 0.5),
                             max_pose_gap_s=ds.get("max_pose_gap_s", 0.5), sky_from=ds.get("sky_from", "poses"),
                             default_sky=ds.get("default_sky"))


def _hypersim(cfg):
    from .hypersim import HypersimSource

    ds = cfg["dataset"]
    return HypersimSource(ds["root"], _static_options(cfg), layout=ds.get("layout", "preprocessed"),
                          splits=ds.get("splits"), depth_kind=ds.get("depth_kind", "planar"), rgb=ds.get("rgb", "tonemap"))


def _waymo(cfg):
    from .waymo import WaymoSource

    ds = cfg["dataset"]
    return WaymoSource(ds["root"], _static_options(cfg), layout=ds.get("layout", "preprocessed"),
                       splits=ds.get("splits"), cameras=ds.get("cameras", (1, 2, 3, 4, 5)),
                       pose_axes=ds.get("pose_axes", "opencv"))


SOURCES = {"kubric": _kubric, "movi_f": _movi_f, "stereo4d": _stereo4d, "pointodyssey": _pointodyssey,
           "dynamic_replica": _dynamic_replica, "mcap": _mcap, "rosbag": _rosbag,
           "vkitti2": _vkitti2, "scannetpp": _scannetpp, "arkitscenes": _arkitscenes,
           "hypersim": _hypersim, "waymo": _waymo}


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
