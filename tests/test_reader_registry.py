"""The reader registry: "module:Class" strings built from their typed constructors, every value
from conf/dataset/<name>.yaml (no default in code), unknown and missing dataset keys an error naming
the key (and the valid ones, or the YAML file)."""
import dataclasses
import inspect
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from common.cli import ConfigError
from pipeline.sources import READERS, build_source, option_parameters, reader_class
from pipeline.sources.kubric import KubricOptions
from pipeline.sources.mcap import McapOptions
from pipeline.sources.recording import RecordingOptions
from pipeline.sources.rosbag import RosbagOptions
from pipeline.static_windows import ConsistencyOptions, RigidCheckOptions, StaticOptions
from pipeline.windows import AlignmentOptions, WindowOptions, WindowPlan

CONF = Path(__file__).resolve().parent.parent / "conf" / "dataset"
RES = {"long_side": 112, "multiple": 14}


class TypedReader:
    """A plug-in written like the built-in readers: built from its signature, not from `(cfg)`."""

    name = "typed"

    def __init__(self, root: str, options: WindowOptions, *, flavour: str):
        self.root, self.options, self.flavour = root, options, flavour


class WholeConfigReader:
    """A plug-in of the original contract: `Class(cfg)`, whatever its parameter is called."""

    name = "whole"

    def __init__(self, config):
        self.config = config


def yaml(name):
    ds = OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml"))
    ds.pop("sample", None)  # the built-in sample's settings (needs output_dir)
    return ds


@pytest.mark.parametrize("name", sorted(READERS))
def test_every_registered_reader_builds_from_its_yaml(name, tmp_path):
    cls = reader_class(READERS[name])
    src = build_source({"resolution": RES, "dataset": dict(yaml(name), root=str(tmp_path))})
    assert type(src) is cls and src.name == name


# --------------------------------------------------------------------------- one place for each value

OPTION_CLASSES = (WindowPlan, WindowOptions, AlignmentOptions, StaticOptions, ConsistencyOptions, RigidCheckOptions,
                  KubricOptions, McapOptions, RecordingOptions, RosbagOptions)


@pytest.mark.parametrize("cls", OPTION_CLASSES, ids=lambda c: c.__name__)
def test_option_classes_declare_no_defaults(cls):
    """Values of settings live in conf/ only: the typed options hold fields and types."""
    defaulted = [f.name for f in dataclasses.fields(cls)
                 if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING]
    assert defaulted == []


@pytest.mark.parametrize("name", sorted(READERS))
def test_reader_constructors_declare_no_defaults(name):
    params = inspect.signature(reader_class(READERS[name])).parameters.values()
    assert [p.name for p in params if p.default is not inspect.Parameter.empty] == []


def _fields(cls, prefix="", skip=()) -> set[str]:
    return {prefix + f.name for f in dataclasses.fields(cls) if f.name not in skip}


def option_keys(cls: type, ds: dict) -> set[str]:
    """The YAML keys (dotted; `window.`/`filters.` are the flat settings' other spelling) that the
    fields of an options class take their values from."""
    if cls is WindowOptions:
        return (_fields(WindowOptions, skip={"long_side", "multiple", "alignment"})
                | _fields(AlignmentOptions, "alignment."))
    if cls is StaticOptions:
        rigid = _fields(RigidCheckOptions, "rigid_check.") if "rigid_check" in ds else set()
        return WindowPlan.settings() | _fields(ConsistencyOptions, "consistency.") | rigid
    if cls is KubricOptions:
        return _fields(KubricOptions, "alignment.", skip={"long_side", "multiple"})
    if cls is McapOptions:
        return {"topics." + f.name[: -len("_topic")] for f in dataclasses.fields(McapOptions)}
    if cls is RosbagOptions:
        return {"topics." + t for t in RosbagOptions.TOPICS} | {"tf_topics", "pose_frame"}
    return _fields(cls)


def yaml_keys(ds: dict) -> set[str]:
    """The YAML's setting keys, dotted to the leaves (`window.x` and `filters.x` as flat `x`)."""
    keys = set()
    for key, value in ds.items():
        if key in ("name", "root"):
            continue
        if key in ("window", "filters"):
            keys |= set(value)
        elif isinstance(value, dict):
            keys |= {f"{key}.{k}" for k in value}
        else:
            keys.add(key)
    return keys


@pytest.mark.parametrize("name", sorted(READERS))
def test_the_yaml_keys_and_the_readers_fields_match_one_to_one(name):
    """Every value a reader takes has its key in conf/dataset/<name>.yaml and every key there is a
    field of the reader's options or a constructor parameter: both ways, so nothing falls back on a
    value in code and nothing in the YAML is silently ignored."""
    cls = reader_class(READERS[name])
    ds = yaml(name)
    options = option_parameters(cls)
    wanted = set()
    for p in inspect.signature(cls).parameters.values():
        if p.name in options:
            wanted |= option_keys(options[p.name], ds)
        elif p.name != "root":
            wanted.add(p.name)
    assert sorted(yaml_keys(ds) - wanted) == [] and sorted(wanted - yaml_keys(ds)) == []


def test_the_dense_rigid_reader_has_its_rigid_check(tmp_path):
    assert "rigid_check" in yaml("vkitti2")
    ds = {k: v for k, v in yaml("vkitti2").items() if k != "rigid_check"}
    with pytest.raises(ConfigError, match=r"rigid_motion=auto needs the rigid_check: section \(conf/dataset/vkitti2.yaml\)"):
        build_source({"resolution": RES, "dataset": dict(ds, root=str(tmp_path))})
    assert build_source({"resolution": RES, "dataset": dict(ds, root=str(tmp_path), rigid_motion="off")}).options.rigid is None


def test_the_settings_come_from_the_yaml(tmp_path):
    """A reader alone gets the values `pipeline.preprocess dataset=<name>` uses, from conf/ (the
    paper's Stereo4D filter, the recordings' poses as recorded), overrides on top."""
    src = build_source("stereo4d", root=tmp_path)
    assert (src.hfov_deg, src.default_split) == (60.0, "train")
    assert (src.options.min_valid_points, src.options.density_level, src.options.alignment.mode) == (10000, "scene", "pose")
    mcap = build_source("mcap", root=tmp_path, depth_scale=0.01)
    assert mcap.options.alignment.mode == "pose" and mcap.rec.depth_scale == 0.01
    bag = build_source("rosbag", root=tmp_path, sync_tolerance_ms=5)
    assert bag.options.alignment.mode == "pose" and bag.rec.sync_tolerance_ms == 5 and bag.ros.tf_topics == ("/tf", "/tf_static")
    po = build_source("pointodyssey", root=tmp_path)
    assert po.options.min_valid_points == 0 and po.options.alignment.mode == "check"


@pytest.mark.parametrize("name, path", [("stereo4d", "hfov_deg"), ("stereo4d", "min_track_length"),
                                        ("kubric", "alignment.max_bbox_error"), ("waymo", "consistency.tolerance"),
                                        ("waymo", "window.min_window_frames"), ("vkitti2", "rigid_check.min_overlap"),
                                        ("mcap", "topics.depth"), ("rosbag", "depth_scale"),
                                        ("pointodyssey", "alignment.min_points"), ("scannetpp", "mesh_far")])
def test_a_missing_key_names_itself_and_its_yaml(name, path, tmp_path):
    """A Python config without a setting (no value in code to fall back on) is an error naming
    the key and the file that holds its value."""
    ds = dict(yaml(name), root=str(tmp_path))
    *parents, key = path.split(".")
    node = ds
    for parent in parents:
        node[parent] = dict(node[parent])
        node = node[parent]
    del node[key]
    with pytest.raises(ConfigError) as err:
        build_source({"resolution": RES, "dataset": ds})
    assert key in str(err.value) and f"conf/dataset/{name}.yaml" in str(err.value)


@pytest.mark.parametrize("name, key, hint", [("stereo4d", "hfov", "hfov_deg"), ("movi_f", "confg", "config"),
                                             ("vkitti2", "camera", "cameras"), ("mcap", "topic", "topics")])
def test_an_unknown_key_names_itself_and_the_valid_ones(name, key, hint, tmp_path):
    with pytest.raises(ValueError) as err:
        build_source({"resolution": RES, "dataset": {"name": name, "root": str(tmp_path), key: 1}})
    msg = str(err.value)
    assert f"unknown key dataset.{key} for dataset {name!r}" in msg
    valid = msg.split("valid keys: ")[1].split(", ")
    assert hint in valid and "root" in valid and key not in valid


def test_a_replaced_setting_says_what_to_use(tmp_path):
    with pytest.raises(ValueError, match="max_time_offset_s is gone: use dataset.pose_sync"):
        build_source({"resolution": RES, "dataset": {"name": "arkitscenes", "root": str(tmp_path),
                                                     "max_time_offset_s": 0.1}})


def test_a_plugin_is_built_the_same_way(tmp_path):
    window = {k: v for k, v in yaml("dynamic_replica").items() if k in WindowOptions.settings() | {"alignment"}}
    ds = {"name": "typed", "root": str(tmp_path), "source_class": f"{__name__}:TypedReader", "flavour": "spicy",
          **window, "window_length": 5, "min_valid_points": 7}
    src = build_source({"resolution": RES, "dataset": ds})
    assert isinstance(src, TypedReader) and src.flavour == "spicy"
    assert (src.options.window_length, src.options.min_valid_points, src.options.long_side) == (5, 7, 112)
    with pytest.raises(ValueError, match=r"unknown key dataset.flavor .*valid keys: .*flavour"):
        build_source({"resolution": RES, "dataset": {**ds, "flavour": None, "flavor": "x"}})
    with pytest.raises(ConfigError, match=r"missing key dataset.flavour"):
        build_source({"resolution": RES, "dataset": {k: v for k, v in ds.items() if k != "flavour"}})


def test_a_plugin_without_options_gets_the_whole_config(tmp_path):
    cfg = {"resolution": RES, "dataset": {"name": "whole", "source_class": f"{__name__}:WholeConfigReader",
                                          "anything": 1}}
    assert build_source(cfg).config is cfg


def test_a_bad_class_string_is_an_error():
    with pytest.raises(ValueError, match="package.module:ClassName"):
        reader_class("pipeline.sources.stereo4d.Stereo4DSource")
    with pytest.raises(ValueError, match="has no reader class 'Nope'"):
        reader_class("pipeline.sources.stereo4d:Nope")


@pytest.mark.parametrize("name", sorted(READERS))
def test_a_reader_alone_from_its_name_and_root(name, tmp_path):
    """`build_source(name, root=...)` (issue 27): the reader a conversion of that dataset builds,
    its settings read from conf/ exactly as `pipeline.preprocess dataset=<name>` composes them."""
    from hydra import compose, initialize_config_dir

    from common.cli import CONF_DIR
    from pipeline.sources import job_config

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        composed = compose("preprocess", overrides=[f"dataset={name}", f"dataset.root={tmp_path}"])
    expected = OmegaConf.to_container(composed, resolve=True)
    expected.pop("hydra", None)
    assert job_config(name, tmp_path) == expected
    alone, in_a_job = build_source(name, root=tmp_path), build_source(expected)
    assert type(alone) is type(in_a_job) and type(alone).__name__ == READERS[name].split(":")[1]
    assert vars(alone).keys() == vars(in_a_job).keys()
    assert {k: repr(v) for k, v in vars(alone).items()} == {k: repr(v) for k, v in vars(in_a_job).items()}
    with pytest.raises(ValueError, match="unknown key dataset.nope"):
        build_source(name, root=tmp_path, nope=1)


def test_job_config_merges_job_settings_over_preprocess_yaml(tmp_path):
    from pipeline.sources import job_config

    base = job_config("kubric", tmp_path)
    cfg = job_config("kubric", tmp_path, job={"num_workers": 3, "shard": {"max_samples": 1}})
    assert cfg["num_workers"] == 3 and cfg["shard"]["max_samples"] == 1
    # a mapping merges key by key: the rest of `shard:` and of the job stay as conf/ has them
    assert cfg["shard"]["jpeg_quality"] == base["shard"]["jpeg_quality"]
    assert {k: v for k, v in cfg.items() if k not in ("num_workers", "shard")} == \
        {k: v for k, v in base.items() if k not in ("num_workers", "shard")}
    with pytest.raises(Exception, match="num_wokers"):
        job_config("kubric", tmp_path, job={"num_wokers": 3})
