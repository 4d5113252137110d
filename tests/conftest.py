"""Shared fixtures: generated Kubric-format scenes with known motion, the committed reference files
(tests/fixtures), a small local Ray."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

# Ray reads its auth mode once, when it is imported; since 2.61 the default is token auth, and a
# test's local cluster (started with this environment) and its client must agree. The tests'
# throwaway local clusters run without auth, so this is set before anything imports ray.
os.environ.setdefault("RAY_AUTH_MODE", "disabled")

from omegaconf import OmegaConf  # noqa: E402

from pipeline import synthetic  # noqa: E402

from .fixtures.movi_f_record import write_movi_f_tfds  # noqa: E402

# Reference files committed with the tests (tests/fixtures/README.md says what each is and where it
# came from): state-dict listings, the released model's reduced forward passes, one MOVi-F record.
FIXTURES = Path(__file__).resolve().parent / "fixtures"


def state_dict_listing(name: str) -> dict[str, tuple[int, ...]]:
    """{tensor name: shape} of a committed state-dict listing (tests/fixtures/<name>, a TSV of
    key, shape, dtype)."""
    shapes = {}
    for line in (FIXTURES / name).read_text().splitlines()[1:]:
        key, shape, _ = line.split("\t")
        shapes[key] = tuple(int(v) for v in shape.strip("()").split(",") if v.strip())
    return shapes


@pytest.fixture(scope="session")
def movi_f_root(tmp_path_factory) -> Path:
    """The TFDS MOVi-F data_dir, written once (read-only: copy it before changing it)."""
    return write_movi_f_tfds(tmp_path_factory.mktemp("movi_f_tfds"))


# Small scenes keep the suite fast; 112 = 8 * 14, so `long_side=112` keeps the pixel grid as is.
SIZE = 112
FRAMES = 8


@pytest.fixture(scope="session")
def scene_spec():
    return synthetic.make_scene(seed=3, num_frames=FRAMES, height=SIZE, width=SIZE)


@pytest.fixture(scope="session")
def scene_dir(tmp_path_factory, scene_spec):
    """One raw Kubric scene folder (read-only: copy it before breaking it)."""
    return synthetic.write_scene(scene_spec, tmp_path_factory.mktemp("kubric") / "train" / "00003")


@pytest.fixture(scope="session")
def raw_root(tmp_path_factory):
    """A raw dataset root with three small scenes: train/00010..00011, validation/00012."""
    root = tmp_path_factory.mktemp("kubric_root")
    synthetic.write_sample_dataset(root / "train", num_scenes=2, seed=10, num_frames=FRAMES, height=SIZE, width=SIZE)
    synthetic.write_sample_dataset(root / "validation", num_scenes=1, seed=12, num_frames=FRAMES, height=SIZE, width=SIZE)
    return root


# conf/preprocess.yaml, read once: the job configs below take its settings instead of repeating them.
PREPROCESS = OmegaConf.to_container(OmegaConf.load(Path(__file__).resolve().parent.parent / "conf" / "preprocess.yaml"))
RESOLUTION = PREPROCESS["resolution"]  # the window options built directly in tests take the job's resolution
JPEG_QUALITY = PREPROCESS["shard"]["jpeg_quality"]  # what the job encodes shards with


def job_config(root, out, **overrides) -> dict:
    """The plain-dict job config (as pipeline.preprocess resolves it) for small test scenes: the
    dataset section is conf/dataset/kubric.yaml's (`dataset_section`), the job's settings small."""
    cfg = {
        "output_dir": str(out), "num_workers": 0, "limit": None, "progress": False,
        "resolution": {"long_side": SIZE, "multiple": 14},
        "shard": {"max_samples": 2, "jpeg_quality": 95},
        # conf/preprocess.yaml's Ray settings, with a small object store for the test machine
        "ray": {**PREPROCESS["ray"], "object_store_memory": 150 * 2**20},
        "dataset": dataset_section("kubric", root),
    }
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if name:
            cfg[section][name] = value
        else:
            cfg[key] = value
    return cfg


def dataset_section(name: str, root, settings: dict | None = None) -> dict:
    """conf/dataset/<name>.yaml (its settings' one place) with `root` and a test's `settings` on
    top: mappings merge key by key, anything else replaces. A window/filter setting given under
    `window:` / `filters:` lands where the YAML keeps it (flat, or in its `window:` section), so a
    test names the settings it is about once, whatever the dataset's spelling."""
    from pipeline.sources import job_config as conf_job_config
    from pipeline.windows import WindowOptions

    ds = conf_job_config(name, root)["dataset"]
    settings = dict(settings or {})
    for section in ("window", "filters"):
        given = settings.pop(section, None) or {}
        for key, value in given.items():
            if key in ds or key not in WindowOptions.settings():
                ds[key] = value
            elif isinstance(ds.get("window"), dict):
                ds["window"][key] = value
            else:
                ds.setdefault(section, {})[key] = value
    return merged(ds, settings)


def reader(name: str, root="/unused", long_side: int | None = None, **dataset):
    """The reader `build_source(name, root=...)` builds (every value from conf/dataset/<name>.yaml and
    conf/preprocess.yaml), with a test's `dataset` settings on top as in `dataset_section` and the
    sample size `long_side` when given. Readers touch their root only when listing scenes."""
    from pipeline.sources import build_source, job_config as conf_job_config

    cfg = conf_job_config(name, root)
    cfg["dataset"] = dataset_section(name, root, dataset)
    if long_side is not None:
        cfg["resolution"]["long_side"] = long_side
    return build_source(cfg)


def merged(base: dict, top: dict) -> dict:
    """`top` on `base`: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in top.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray for the whole session (starting one costs seconds)."""
    import ray

    if ray.is_initialized():  # a job run earlier with num_workers > 0 started (and keeps) its own
        ray.shutdown()
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=150 * 2**20, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.path.dirname(os.path.dirname(__file__))}})
    yield ray
    ray.shutdown()
