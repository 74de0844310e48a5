"""The one semantic layer table (Unity-style layers): id, name, colour, optional group.

Layer ids are what every sensor writes: LiDAR ``label.npy``, camera ``semantic.png`` and the
per-face ids of exported meshes all come from the same :class:`LayerTable`. Id 0 is reserved for
"none" (no return / sky / background). Groups bundle layers into one class for binary exports
(e.g. group ``tree`` = ``tree_trunk`` + ``tree_canopy``).

**Thing or stuff** (as COCO panoptic's ``isthing``): an instance whose class layer is a *thing*
(countable objects: cars, people, poles, trees, furniture ...) gets 2D/3D boxes from the
labelers (:mod:`sim.labelers`); *stuff* (amorphous or structural regions: ground, road, sidewalk,
building, window, roof, vegetation, wall, fence, floor, ceiling, and ``none``) gets pixel and
point counts only, and one segment per layer in the COCO panoptic export. Built-in defaults:
:data:`STUFF_LAYERS`; a layer added by a scene or library is a thing unless its row says
``thing: false``. ``to_json`` writes ``thing`` only where it differs from that default.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError

MAX_LAYER_ID = 65535  # label.npy is uint16


@dataclass(frozen=True)
class Layer:
    id: int
    name: str
    color: tuple[int, int, int]
    group: str | None = None
    thing: bool = True


# Built-in layers that are stuff (no boxes; see the module docstring); every other layer is a thing.
STUFF_LAYERS = frozenset({"none", "ground", "road", "sidewalk", "building", "window", "roof", "vegetation",
                          "wall", "fence", "floor", "ceiling"})


def default_thing(name: str) -> bool:
    """The thing/stuff default of a layer name: stuff for :data:`STUFF_LAYERS`, else a thing."""
    return name not in STUFF_LAYERS


# Built-in layers. Ids are stable: datasets written by one version stay readable by the next.
_BUILTIN: list[tuple[int, str, tuple[int, int, int], str | None]] = [
    (0, "none", (0, 0, 0), None),
    (1, "ground", (110, 100, 80), None),
    (2, "road", (128, 64, 128), None),
    (3, "sidewalk", (244, 35, 232), None),
    (4, "building", (70, 70, 70), None),
    (5, "window", (102, 178, 255), None),
    (6, "door", (153, 76, 0), None),
    (7, "roof", (140, 40, 40), None),
    (8, "tree_trunk", (120, 80, 30), "tree"),
    (9, "tree_canopy", (107, 142, 35), "tree"),
    (10, "vegetation", (152, 251, 152), None),
    (11, "car", (0, 0, 142), "vehicle"),
    (12, "wheel", (20, 20, 60), "vehicle"),
    (13, "pole", (153, 153, 153), None),
    (14, "sign", (220, 220, 0), None),
    (15, "wall", (102, 102, 156), None),
    (16, "fence", (190, 153, 153), None),
    (17, "floor", (180, 165, 140), None),
    (18, "ceiling", (230, 230, 230), None),
    (19, "desk", (255, 127, 80), "furniture"),
    (20, "chair", (255, 200, 0), "furniture"),
    (21, "shelf", (160, 82, 45), "furniture"),
    (22, "bench", (210, 180, 140), "furniture"),
    (23, "rack", (255, 140, 0), None),
    (24, "machine", (0, 128, 128), None),
    (25, "person", (220, 20, 60), None),
    (26, "column", (128, 128, 0), None),
    (27, "crate", (205, 133, 63), None),
]


@dataclass
class LayerTable:
    """Registry of semantic layers, looked up by name or id."""

    layers: list[Layer] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._by_name = {}
        self._by_id = {}
        for layer in list(self.layers):
            self._index(layer)

    def _index(self, layer: Layer) -> None:
        self._by_name[layer.name] = layer
        self._by_id[layer.id] = layer

    @classmethod
    def builtin(cls) -> "LayerTable":
        return cls([Layer(i, n, c, g, default_thing(n)) for i, n, c, g in _BUILTIN])

    def add(self, name: str, color: tuple[int, int, int] | None = None, id: int | None = None,
            group: str | None = None, *, source: str | None = None, field: str = "layers",
            thing: bool | None = None) -> Layer:
        """Add a layer (id = next free one unless given; ``thing`` default :func:`default_thing`);
        re-adding an identical layer is a no-op."""
        if not isinstance(name, str) or not name:
            raise ConfigError(source, field, f"layer name must be a non-empty string, got {name!r}")
        if name in self._by_name:
            old = self._by_name[name]
            if (id is None or id == old.id) and (color is None or tuple(color) == old.color):
                return old
            raise ConfigError(source, field, f"expected a new layer name or the same id/colour, got '{name}' which already exists with id {old.id}")
        if id is None:
            id = max(self._by_id, default=0) + 1
        if not (0 < int(id) <= MAX_LAYER_ID):
            raise ConfigError(source, field, f"layer id must be in 1..{MAX_LAYER_ID}, got {id}")
        if id in self._by_id:
            raise ConfigError(source, field, f"expected a free layer id, got {id} (taken by '{self._by_id[id].name}')")
        if color is None:
            rng = np.random.default_rng(int(id))
            color = tuple(int(v) for v in rng.integers(40, 256, 3))
        color = _check_color(color, source, field)
        layer = Layer(int(id), name, color, group, default_thing(name) if thing is None else bool(thing))
        self.layers.append(layer)
        self._index(layer)
        return layer

    def id_of(self, name: str, *, source: str | None = None, field: str = "layer") -> int:
        try:
            return self._by_name[name].id
        except KeyError:
            known = ", ".join(sorted(self._by_name))
            raise ConfigError(source, field, f"expected a known layer ({known}), got unknown layer '{name}'") from None

    def __getitem__(self, key: int | str) -> Layer:
        return self._by_id[key] if isinstance(key, (int, np.integer)) else self._by_name[key]

    def __contains__(self, key: int | str) -> bool:
        return (key in self._by_id) if isinstance(key, (int, np.integer)) else (key in self._by_name)

    def __iter__(self):
        return iter(sorted(self.layers, key=lambda l: l.id))

    def __len__(self) -> int:
        return len(self.layers)

    def group_ids(self, group_or_layer: str) -> list[int]:
        """Ids of all layers in a group (or the single layer of that name)."""
        ids = [l.id for l in self.layers if l.group == group_or_layer]
        if not ids:
            ids = [self.id_of(group_or_layer, field="class")]
        return sorted(ids)

    def palette(self) -> np.ndarray:
        """(max_id + 1, 3) uint8 colour lookup table, index = layer id."""
        lut = np.zeros((max(self._by_id) + 1, 3), np.uint8)
        for l in self.layers:
            lut[l.id] = l.color
        return lut

    def to_json(self) -> list[dict]:
        return [{"id": l.id, "name": l.name, "color": list(l.color), "group": l.group,
                 **({} if l.thing == default_thing(l.name) else {"thing": l.thing})} for l in self]

    def thing_ids(self) -> set[int]:
        """Ids of the layers that are things (get boxes)."""
        return {l.id for l in self.layers if l.thing}

    @classmethod
    def from_json(cls, rows: list[dict]) -> "LayerTable":
        return cls([Layer(int(r["id"]), r["name"], tuple(r["color"]), r.get("group"),
                          bool(r.get("thing", default_thing(r["name"])))) for r in rows])


def _check_color(color, source, field) -> tuple[int, int, int]:
    try:
        c = tuple(int(v) for v in color)
    except (TypeError, ValueError):
        raise ConfigError(source, field, f"colour must be 3 integers 0-255, got {color!r}") from None
    if len(c) != 3 or not all(0 <= v <= 255 for v in c):
        raise ConfigError(source, field, f"colour must be 3 integers 0-255, got {color!r}")
    return c
