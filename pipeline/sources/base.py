"""What every dataset reader provides to the job: a list of scenes and a converter per scene."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol

from ..shards import Sample


class SceneError(ValueError):
    """The scene's input is broken; the message is the reason written to the report."""


class SceneFiltered(Exception):
    """The scene is fine but does not pass a configured quality filter (reason in the message;
    `counts`: the filter's numbers, written to the job's report)."""

    def __init__(self, message: str, counts: dict | None = None):
        super().__init__(message)
        self.counts = counts


@dataclass(frozen=True)
class SceneRef:
    """A scene to convert: enough to find it again, nothing loaded yet."""

    scene_id: str
    split: str
    location: str  # a folder, a file, or a file plus a record offset; the reader knows
    extra: dict = field(default_factory=dict, hash=False, compare=False)


class Source(Protocol):
    name: str

    def list_scenes(self) -> list[SceneRef]:
        """Every scene of the configured root and splits, in a stable order."""

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        """The samples of one scene; raises SceneError or SceneFiltered."""

    # Optional, for a reader whose scenes share the decoding of one input (Waymo: the cameras of a
    # segment): `shared_input(ref)` names the input a scene is read from (None: nothing shared), and
    # the job gives consecutive refs of one input to one task, which converts them with
    # `convert_together(refs)`: each ref with its samples' iterator, in order, the iterator raising
    # that scene's SceneError / SceneFiltered when read (`convert_scenes` below).


def shared_input_runs(source, refs: list[SceneRef]) -> list[list[SceneRef]]:
    """`refs` cut into the runs one task must convert together (consecutive refs of one shared
    input); one ref per run for a reader without `shared_input`."""
    key = getattr(source, "shared_input", None)
    if key is None:
        return [[r] for r in refs]
    runs: list[list[SceneRef]] = []
    for ref in refs:
        k = key(ref)
        if runs and k is not None and k == key(runs[-1][-1]):
            runs[-1].append(ref)
        else:
            runs.append([ref])
    return runs


def convert_scenes(source, refs: list[SceneRef]) -> Iterator[tuple[SceneRef, Iterator[Sample]]]:
    """Each ref of a task with its samples' iterator, in order (`convert_together` where the reader
    has it). Nothing is converted before an iterator is read."""
    together = getattr(source, "convert_together", None)
    if together is not None:
        return together(refs)
    return ((ref, source.convert(ref)) for ref in refs)


def sanitise_key(text: str) -> str:
    """A WebDataset key part: no dots (the reader splits at the first dot), no path separators."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)



# The listing recipe the folder-per-scene readers share: the root checked, the scene folders found
# at <root>/<scene>/ or <root>/<split>/<scene>/, the refs in the job's stable order.

def require_folder(root: Path) -> None:
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root {root} is not a folder")


def marked_scene_folders(root: Path, marker: str) -> list[tuple[str | None, Path]]:
    """(split folder name, or None at the top, and the match) of every ``<root>/<scene>/<marker>``
    and ``<root>/<split>/<scene>/<marker>`` (`marker` a glob pattern), each depth in name order."""
    found = []
    for match in sorted(root.glob(f"*/{marker}")) + sorted(root.glob(f"*/*/{marker}")):
        rel = match.relative_to(root).parts
        found.append((rel[0] if len(rel) > 2 else None, match))
    return found


def in_order(refs: list[SceneRef], splits) -> list[SceneRef]:
    """`refs` by (split, scene id), the order the job relies on; only those of `splits` (all when empty)."""
    return sorted((r for r in refs if not splits or r.split in splits), key=lambda r: (r.split, r.scene_id))
