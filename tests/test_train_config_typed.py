"""The trainer's typed component configs: built from their YAML nodes, unknown and missing keys refused."""
import dataclasses

import pytest

from train import config as train_config
from train.config import DataConfig, TrainerConfig, ValidationConfig, typed
from train.state import TrainState

from .test_train_support import smoke_config


def test_the_yaml_nodes_fill_every_field_and_nothing_else(tmp_path):
    cfg = smoke_config(tmp_path / "root", tmp_path / "run")
    t = TrainerConfig.from_node(cfg["trainer"])
    assert (t.checkpoint_every, t.log_every, t.threads) == (4, 1000, 2)  # smoke curriculum + test override
    d = DataConfig.from_node(cfg["data"])
    assert d.loader_fields()["crop_sizes"] == [[56, 56], [42, 70]] and set(d.loader_fields()) == {
        "clip_frames", "stride_max", "crop_sizes", "zoom", "jitter", "max_tracks", "batch_size", "num_workers",
        "shuffle_buffer", "clips_per_window", "worker_mode"}
    assert ValidationConfig.from_node(cfg["validation"]).size == [56, 56]


@pytest.mark.parametrize("cls,node", [(TrainerConfig, "trainer"), (DataConfig, "data"), (ValidationConfig, "validation")])
def test_unknown_and_missing_keys_are_errors_naming_them(tmp_path, cls, node):
    values = smoke_config(tmp_path / "root", tmp_path / "run")[node]
    with pytest.raises(ValueError, match=rf"{node}: unknown key\(s\) bogus \(valid: .*{dataclasses.fields(cls)[0].name}"):
        cls.from_node({**values, "bogus": 1})
    first = dataclasses.fields(cls)[0].name
    with pytest.raises(ValueError, match=rf"{node}: missing key\(s\) {first} "):
        cls.from_node({k: v for k, v in values.items() if k != first})


def test_a_misspelt_trainer_key_on_the_command_line_stops_the_run(tmp_path):
    from train import distributed
    from train.trainer import Trainer

    cfg = smoke_config(tmp_path / "root", tmp_path / "run", "+trainer.chekpoint_every=3")
    with pytest.raises(ValueError, match="unknown key.*chekpoint_every.*checkpoint_every"):
        Trainer(cfg, distributed.setup("cpu"))


def test_typed_builds_a_plain_dataclass():
    @dataclasses.dataclass
    class Two:
        a: int
        b: str

    assert typed(Two, {"a": 1, "b": "x"}, "two") == Two(1, "x")
    with pytest.raises(ValueError, match="two: missing key\\(s\\) b"):
        typed(Two, {"a": 1}, "two")
    assert train_config.typed is typed


def test_train_state_round_trips_through_its_state_dict():
    s = TrainState(step=7, stage_index=1, stage="II", stage_step=3, stage_done=True,
                   counters={"nan_skips": 1, "data_errors": 4}, epoch_data_errors=None)
    back = TrainState()
    back.load_state_dict(s.state_dict())
    assert back == s
    back.counters["nan_skips"] += 1
    assert s.counters["nan_skips"] == 1  # the state dict is a copy


def test_the_trainer_builds_its_loader_from_the_data_node(tmp_path):
    from train import distributed
    from train.trainer import Trainer

    cfg = smoke_config(tmp_path / "root", tmp_path / "run", "data.num_workers=2")
    trainer = Trainer(cfg, distributed.setup("cpu"))
    (tmp_path / "root" / "kubric" / "train").mkdir(parents=True)
    (tmp_path / "root" / "kubric" / "train" / "a.tar").write_bytes(b"")
    loader = trainer.build_loader(trainer.plans[1])
    c = loader.cfg
    assert (c.clip_frames, c.crop_sizes, c.zoom, c.num_workers, c.seed) == ((4, 6), [(56, 56), (42, 70)], (1.0, 1.2), 2, 1)
    assert c.shards == {"kubric": str(tmp_path / "root" / "kubric" / "train")} and c.batches_per_epoch == 4
    assert loader.position_at(3, 5).state_dict() == {"epoch": 3, "batch": 5, "lanes": 2, "world_size": 1}


def test_data_position_round_trips_through_its_state_dict():
    from train.data import DataPosition

    back = DataPosition()
    back.load_state_dict(DataPosition(2, 7, 3, 4).state_dict())
    assert back == DataPosition(2, 7, 3, 4)
