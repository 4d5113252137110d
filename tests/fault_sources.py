"""A Kubric source that dies hard on one scene, to test interruption and worker death.

Selected with `dataset.source_class=tests.fault_sources:CrashOnce`; it kills its own process
(`os._exit`, as an OOM kill or preemption would) when it reaches `dataset.crash_scene`, once:
the marker file `dataset.crash_marker` records that the crash happened.
"""
import os
from pathlib import Path

from pipeline.sources import build_source


class CrashOnce:
    name = "kubric"

    def __init__(self, cfg):
        own = ("source_class", "crash_scene", "crash_marker")  # this plug-in's keys, not the inner reader's
        self.inner = build_source({**cfg, "dataset": {k: v for k, v in cfg["dataset"].items() if k not in own}})
        self.crash_scene = cfg["dataset"]["crash_scene"]
        self.marker = Path(cfg["dataset"]["crash_marker"])

    def list_scenes(self):
        return self.inner.list_scenes()

    def convert(self, ref):
        if ref.scene_id == self.crash_scene and not self.marker.exists():
            self.marker.write_text("crashed")
            os._exit(17)
        return self.inner.convert(ref)
