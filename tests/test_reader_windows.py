"""The shared window module: window planning, options from config, sparse depth splatting."""
import numpy as np
import pytest

from common import geometry as geo
from common.cli import ConfigError
from pipeline.sources import build_source
from pipeline.windows import WindowOptions, WindowPlan, plan_windows, sparse_depth

from .conftest import RESOLUTION
from .test_reader_registry import yaml


def starts(windows):
    return [(int(w[0]), len(w), int(np.diff(w).max()) if len(w) > 1 else 0) for w in windows]


def plan(**window):
    """The window plan of a reader built from its YAML (conf/dataset/dynamic_replica.yaml) with `window` on top."""
    return build_source("dynamic_replica", root="/unused", **window).options


def test_window_length_stride_overlap_and_frame_stride():
    one = {"frame_stride": 1, "window_stride": None}
    assert starts(plan_windows(10, plan(window_length=4, **one))) == [(0, 4, 1), (4, 4, 1)]
    assert starts(plan_windows(10, plan(window_length=4, window_stride=2))) == [(0, 4, 1), (2, 4, 1), (4, 4, 1), (6, 4, 1)]
    # frame stride 2: a window spans 7 source frames; windows do not overlap without a window stride
    assert starts(plan_windows(20, plan(window_length=4, frame_stride=2, window_stride=None))) == [(0, 4, 2), (8, 4, 2)]
    # shorter than one window: one short window if long enough, else none
    assert starts(plan_windows(5, plan(window_length=8, min_window_frames=3, **one))) == [(0, 5, 1)]
    assert plan_windows(2, plan(window_length=8, min_window_frames=3, **one)) == []
    assert starts(plan_windows(6, plan(window_length=None, **one))) == [(0, 6, 1)]


def settings(name="dynamic_replica"):
    """(the flat window/filter settings, the other keys) of conf/dataset/<name>.yaml, `resolution` merged
    in as the readers' factories do."""
    ds = dict(yaml(name), resolution=RESOLUTION)
    flat = {k: v for k, v in ds.items() if k in WindowOptions.settings()}
    return flat, {k: v for k, v in ds.items() if k not in flat}


def test_options_from_config_sections_and_unknown_keys():
    flat, rest = settings()
    window = {k: flat[k] for k in WindowPlan.settings()}
    filters = {k: v for k, v in flat.items() if k not in window}
    cfg = {**rest, "resolution": {"long_side": 224, "multiple": 14}, "window": {**window, "window_length": 12, "frame_stride": 2},
           "filters": {**filters, "min_valid_points": 5}, "alignment": {**rest["alignment"], "mode": "fit"}}
    opts = WindowOptions.from_config(cfg)
    assert (opts.long_side, opts.window_length, opts.frame_stride, opts.min_valid_points) == (224, 12, 2, 5)
    assert opts.alignment.mode == "fit"
    with pytest.raises(ValueError, match="unknown window/filter settings"):
        WindowOptions.from_config({**rest, **flat, "filters": {"min_points": 3}})
    with pytest.raises(ValueError, match="alignment.mode"):
        WindowOptions.from_config({**rest, **flat, "alignment": {**rest["alignment"], "mode": "guess"}})
    # no value in code: a setting the config lacks is an error naming it and where it belongs
    with pytest.raises(ConfigError, match=r"conf/dataset/x.yaml: missing key\(s\) min_motion"):
        WindowOptions.from_config({**rest, **{k: v for k, v in flat.items() if k != "min_motion"}}, "conf/dataset/x.yaml")
    with pytest.raises(ConfigError, match=r"conf/dataset/x.yaml alignment: missing key\(s\) min_points"):
        WindowOptions.from_config({**rest, **flat, "alignment": {k: v for k, v in rest["alignment"].items() if k != "min_points"}},
                                  "conf/dataset/x.yaml")


def test_flat_setting_names_are_accepted_validated_and_agree_with_the_sections():
    """`dataset.min_valid_points` (flat, the documented name) = `dataset.filters.min_valid_points`."""
    from pipeline.static_windows import StaticOptions

    base, rest = settings()
    flat = WindowOptions.from_config({**rest, **base, "min_valid_points": 7, "window_length": 6, "density_level": "scene",
                                      "root": "/x", "hfov_deg": 60.0})  # reader keys are not settings
    others = {k: v for k, v in base.items() if k not in ("min_valid_points", "window_length", "density_level")}
    nested = WindowOptions.from_config({**rest, **others, "filters": {"min_valid_points": 7, "density_level": "scene"},
                                        "window": {"window_length": 6}})
    assert flat == nested and (flat.min_valid_points, flat.window_length, flat.density_level) == (7, 6, "scene")
    # the same value in both spellings is fine; different values are an error naming both
    assert WindowOptions.from_config({**rest, **base, "min_valid_points": 7, "filters": {"min_valid_points": 7}}).min_valid_points == 7
    with pytest.raises(ValueError, match=r"dataset.filters.min_valid_points=5 and dataset.min_valid_points=7 disagree"):
        WindowOptions.from_config({**rest, **base, "min_valid_points": 7, "filters": {"min_valid_points": 5}})
    with pytest.raises(ValueError, match=r"unknown window/filter settings \['window.min_point'\]; known: .*min_valid_points"):
        WindowOptions.from_config({**rest, **base, "window": {"min_point": 3}})
    with pytest.raises(ValueError, match="density_level must be scene or window"):
        WindowOptions.from_config({**rest, **base, "density_level": "clip"})
    # the static readers' options read the flat names too (frame-stride ranges included); their
    # windows have no track filters, so a filter setting is unknown there
    static = yaml("hypersim")
    st = StaticOptions.from_config({"resolution": RESOLUTION, "consistency": static["consistency"], "layout": "raw",
                                    "frame_stride": [1, 3], "window_length": 5, "window_stride": None, "min_window_frames": 2})
    assert st.stride_range == (1, 3) and st.window.window_length == 5 and st.window.frame_stride == 1
    with pytest.raises(ValueError, match=r"unknown window/filter settings \['window.min_valid_points'\]"):
        StaticOptions.from_config({**static, "resolution": RESOLUTION, "window": {**static["window"], "min_valid_points": 3}})


@pytest.mark.parametrize("name", ["stereo4d", "pointodyssey", "dynamic_replica", "mcap"])
def test_every_motion_reader_takes_the_flat_names_from_its_config(name, tmp_path):
    """Each motion reader's factory, from its conf/dataset/<name>.yaml (flat names) with a flat
    override, a nested one, and a disagreeing pair."""
    from omegaconf import OmegaConf

    from pathlib import Path

    from pipeline.sources import build_source

    conf = Path(__file__).resolve().parent.parent / "conf" / "dataset" / f"{name}.yaml"
    ds = OmegaConf.to_container(OmegaConf.load(conf))
    assert "min_valid_points" in ds and "filters" not in ds and "window" not in ds  # flat in the yaml
    cfg = {"resolution": {"long_side": 112, "multiple": 14}, "dataset": dict(ds, root=str(tmp_path), min_valid_points=3)}
    assert build_source(cfg).options.min_valid_points == 3
    cfg["dataset"].pop("min_track_length", None)
    cfg["dataset"]["filters"] = {"min_valid_points": 3, "min_track_length": 4}  # same value twice: fine
    assert build_source(cfg).options.min_track_length == 4
    cfg["dataset"]["filters"] = {"min_valid_points": 9}
    with pytest.raises(ValueError, match="disagree"):
        build_source(cfg)


def test_sparse_depth_keeps_the_nearest_point_per_pixel():
    k = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    pts = np.array([[[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.2, 0.0, 2.0], [0.0, 0.0, -1.0]]])
    valid = np.array([[True, True, True, True]])
    d = sparse_depth(pts, valid, k[None], np.eye(4)[None], (10, 10))
    assert d[0, 4, 4] == 0  # (4.5, 4.5) rounds up to pixel (5, 5)
    assert d[0, 5, 5] == pytest.approx(1.0) and d[0, 5, 6] == pytest.approx(2.0)
    assert (d > 0).sum() == 2  # the point behind the camera is dropped
    uv, _ = geo.project(pts[0, :3], k)
    assert np.allclose(uv[2], [5.5, 4.5])


def test_flat_name_is_the_command_line_override(tmp_path):
    """`python -m pipeline.preprocess dataset=stereo4d dataset.min_valid_points=5` composes (the yaml
    declares the flat names) and reaches the reader's options."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from pipeline.sources import build_source

    conf = str(Path(__file__).resolve().parent.parent / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("preprocess", overrides=["dataset=stereo4d", f"dataset.root={tmp_path}",
                                               "dataset.min_valid_points=5", "dataset.density_level=window"])
    opts = build_source(OmegaConf.to_container(cfg, resolve=True)).options
    assert (opts.min_valid_points, opts.density_level, opts.min_track_length) == (5, "window", 2)
