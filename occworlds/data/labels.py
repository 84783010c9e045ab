"""Label schemes: which class each voxel id means in each public occupancy dataset, and how to move
labels from one scheme to another.

Every source numbers its classes its own way. The same nuScenes drivable surface is 11 in Occ3D-nuScenes,
10 in OpenOcc and 11 in SurroundOcc, whose 0 is *empty* where Occ3D's 0 is *others*; free space is 17,
16, 0, 15 (stored as 23) or 10. A frame read under the wrong scheme is not an error of shape or range:
OpenOcc's free (16) read as Occ3D is vegetation, and the frame is 90 % trees. So a scheme is data
(:class:`LabelScheme`, one row of :data:`LABEL_SCHEMES`), every index names the scheme of its frames,
every read checks the frame against it (:func:`check_labels`), and :func:`detect_schemes` names the
scheme a frame does fit.

Moving labels between schemes goes through one shared vocabulary, Occ3D-nuScenes' class names: each
scheme says which Occ3D-nuScenes class each of its classes is (``vocabulary``). A class of the source
becomes the target class of the same vocabulary word (the target's ``representatives`` choose where
several share it, as Waymo's sign, pole, traffic light and building all are *manmade*); a word the
target lacks becomes its *others* class where it has one, else the voxel is ignored: free and outside
both masks, as Occ3D marks what it did not observe. :func:`label_mapping` gives the table,
:func:`remap_frame` applies it, and :func:`describe_mapping` says in words what merged or was dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..contract import OCC3D_CLASS_NAMES, OccupancySpec
from ..errors import InputError, OccworldsError

__all__ = [
    "IGNORED",
    "LABEL_SCHEMES",
    "LabelError",
    "LabelScheme",
    "check_labels",
    "describe_mapping",
    "detect_schemes",
    "get_scheme",
    "label_mapping",
    "remap_frame",
    "same_labels",
    "scheme_of_grid",
    "scheme_of_spec",
]

IGNORED = -1  # a label_mapping entry: the voxel has no class in the target scheme and is masked out
GROUND_WORDS = ("driveable_surface", "other_flat", "sidewalk", "terrain")  # what a crop may align on


class LabelError(OccworldsError, ValueError):
    """Labels that do not fit the scheme they are read under, or a mapping that cannot be made."""


@dataclass(frozen=True)
class LabelScheme:
    """The classes of one source's voxel ids.

    ``class_names[i]`` is the name of id ``i``, free included; ``vocabulary[i]`` the Occ3D-nuScenes class
    it corresponds to (the same names by default), through which schemes map onto each other.
    Mapping into this scheme, ``representatives`` picks the class of a word that several classes share,
    and ``covers`` lets a class take in more words than its own (Waymo's *vehicle* takes in nuScenes'
    bus and truck). ``ignore`` is an id the source's files use for voxels without a label (SurroundOcc's
    255), which occworlds stores as free and unobserved; ``road`` is the class a crop aligns on the
    model's ground layer.
    """

    name: str
    title: str
    class_names: tuple[str, ...]
    free: int
    road: str
    source: str  # where the ids are defined
    dtype: str = "uint8"  # how the source stores them
    ignore: int | None = None
    vocabulary: tuple[str, ...] = ()
    representatives: dict[str, str] = field(default_factory=dict)  # vocabulary word -> this scheme's class
    covers: dict[str, tuple[str, ...]] = field(default_factory=dict)  # class -> more words it takes in a mapping

    def __post_init__(self) -> None:
        if not self.vocabulary:
            object.__setattr__(self, "vocabulary", self.class_names)
        unknown = sorted(set(self.vocabulary) - set(OCC3D_CLASS_NAMES))
        if len(self.vocabulary) != len(self.class_names) or unknown:
            raise InputError(f"{self.name}: vocabulary must give an Occ3D-nuScenes class per id; unknown: {unknown}.")
        if self.vocabulary[self.free] != "free" or self.road not in self.class_names:
            raise InputError(f"{self.name}: id {self.free} must be free and {self.road!r} one of its classes.")

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    @property
    def road_id(self) -> int:
        return self.class_names.index(self.road)

    @property
    def ground_ids(self) -> list[int]:
        """The classes of the ground (road, other flat, sidewalk, terrain in Occ3D-nuScenes' words)."""
        return [i for i, word in enumerate(self.vocabulary) if word in GROUND_WORDS]

    def describe(self) -> str:
        """``OpenOcc (16 = free)``: the title and free id, for messages."""
        return f"{self.title} ({self.free} = free)"

    def grid_entry(self) -> dict[str, object]:
        """The label fields of a scene index's ``grid``."""
        return {
            "labels": self.name,
            "num_classes": self.num_classes,
            "free_class": self.free,
            "class_names": list(self.class_names),
        }


def _words(text: str) -> tuple[str, ...]:
    return tuple(text.split())


_NUSCENES_LIDARSEG = OCC3D_CLASS_NAMES[1:17]  # barrier .. vegetation, ids 1..16 in every nuScenes-derived set

OCC3D_NUSCENES = LabelScheme(
    "occ3d-nuscenes",
    "Occ3D-nuScenes",
    OCC3D_CLASS_NAMES,
    free=17,
    road="driveable_surface",
    source="Occ3D README: 0..16 as nuScenes-lidarseg, 17 free; also OccWorld's and the synthetic world's",
)
OPENOCC = LabelScheme(
    "openocc",
    "OpenOcc",
    _words(
        "car truck trailer bus construction_vehicle bicycle motorcycle pedestrian traffic_cone barrier "
        "driveable_surface other_flat sidewalk terrain manmade vegetation free"
    ),
    free=16,
    road="driveable_surface",
    source="OpenDriveLab OccNet, OpenOcc v2 (the occupancy and flow challenge): no 'others', 16 free",
    dtype="int32",
)
SURROUNDOCC = LabelScheme(
    "surroundocc",
    "SurroundOcc",
    ("free", *_NUSCENES_LIDARSEG),
    free=0,
    road="driveable_surface",
    source="SurroundOcc: sparse (x, y, z, label) voxels; 0 empty, 1..16 nuScenes-lidarseg, 255 ignore",
    ignore=255,
)
OPENOCCUPANCY = replace(  # SurroundOcc's ids, under its own name
    SURROUNDOCC,
    name="openoccupancy",
    title="OpenOccupancy",
    source="OpenOccupancy (nuScenes-Occupancy): sparse (z, y, x, label) voxels; 0 empty, 1..16 nuScenes-lidarseg",
)
OCC3D_WAYMO = LabelScheme(
    "occ3d-waymo",
    "Occ3D-Waymo",
    _words(
        "general_object vehicle pedestrian sign cyclist traffic_light pole construction_cone bicycle "
        "motorcycle building vegetation tree_trunk road walkable free"
    ),
    free=15,  # stored as 23 in the files; the reader maps it
    road="road",
    source="Occ3D README (Occ3D-Waymo): 0..14, 15 free, stored as 23 in voxel_label",
    vocabulary=_words(
        "others car pedestrian manmade bicycle manmade manmade traffic_cone bicycle motorcycle manmade "
        "vegetation vegetation driveable_surface sidewalk free"
    ),
    representatives={"manmade": "building"},
    covers={
        "vehicle": ("bus", "construction_vehicle", "trailer", "truck"),
        "walkable": ("other_flat", "terrain"),
        "general_object": ("barrier",),
    },
)
UNIOCC = LabelScheme(
    "uniocc",
    "UniOcc",
    _words("undefined car bicycle motorcycle pedestrian traffic_cone vegetation road terrain building free"),
    free=10,
    road="road",
    source="UniOcc (tasl-lab/UniOcc, uniocc_viz.py): 0 undefined .. 9 building, 10 free",
    vocabulary=_words(
        "others car bicycle motorcycle pedestrian traffic_cone vegetation driveable_surface terrain manmade free"
    ),
    covers={"car": ("bus", "construction_vehicle", "trailer", "truck")},
)

LABEL_SCHEMES: dict[str, LabelScheme] = {
    s.name: s for s in (OCC3D_NUSCENES, OPENOCC, SURROUNDOCC, OPENOCCUPANCY, OCC3D_WAYMO, UNIOCC)
}


def get_scheme(name: str | LabelScheme) -> LabelScheme:
    """The scheme called `name` (one of :data:`LABEL_SCHEMES`)."""
    if isinstance(name, LabelScheme):
        return name
    if name not in LABEL_SCHEMES:
        raise LabelError(f"Unknown label scheme {name!r}; the known ones are {', '.join(LABEL_SCHEMES)}.")
    return LABEL_SCHEMES[name]


def scheme_of_spec(spec: OccupancySpec) -> LabelScheme:
    """The scheme of the occupancy a model expects (``model.occupancy``), as :func:`scheme_of_grid` finds it."""
    return scheme_of_grid(
        {"num_classes": spec.num_classes, "free_class": spec.free_class, "class_names": spec.class_names}
    )


def scheme_of_grid(grid: dict) -> LabelScheme:
    """The scheme of a scene index's ``grid``: the one it names, else the known scheme with its class
    names and free id, else one made from its entries (a dataset of its own classes)."""
    if "labels" in grid:
        scheme = get_scheme(grid["labels"])
        if grid.get("num_classes", scheme.num_classes) != scheme.num_classes:
            raise LabelError(
                f"The index names the {scheme.describe()} labels but {grid['num_classes']} classes; "
                f"{scheme.title} has {scheme.num_classes}. Fix 'num_classes' or 'labels' in index.json."
            )
        return scheme
    K, free = grid["num_classes"], grid["free_class"]
    names = tuple(grid.get("class_names") or (OCC3D_CLASS_NAMES if (K, free) == (18, 17) else ()))
    for scheme in LABEL_SCHEMES.values():
        if (scheme.class_names, scheme.free) == (names, free):
            return scheme
    names = names if len(names) == K else tuple(f"class_{i}" for i in range(K))
    vocabulary = tuple(n if n in OCC3D_CLASS_NAMES else "others" for n in names)
    vocabulary = tuple("free" if i == free else v for i, v in enumerate(vocabulary))
    road = next((n for n in names if n in ("driveable_surface", "road")), names[0])
    return LabelScheme("custom", "its own labels", names, free, road, "the index's class_names", vocabulary=vocabulary)


# ---- checking and detecting ---------------------------------------------------------------------------


def _counts(semantics: np.ndarray) -> np.ndarray:
    """(ids,) voxels per id of an integer array; negative ids are not counted (no scheme has them)."""
    flat = semantics.reshape(-1)
    return np.bincount(flat[flat >= 0] if flat.size and flat.min() < 0 else flat)


def _outside(counts: np.ndarray, scheme: LabelScheme) -> np.ndarray:
    """The counts of ids beyond `scheme`'s classes, its "no label" id left out (no error)."""
    outside = counts[scheme.num_classes :].copy()
    if scheme.ignore is not None and scheme.ignore - scheme.num_classes < len(outside):
        outside[scheme.ignore - scheme.num_classes] = 0
    return outside


def fits(semantics: np.ndarray, scheme: LabelScheme, counts: np.ndarray | None = None) -> bool:
    """Whether a frame's ids can be `scheme`'s: all in range (or its ignore id), and free the most common."""
    counts = _counts(semantics) if counts is None else counts
    if semantics.size and semantics.min() < 0:
        return False
    known = counts[: scheme.num_classes]
    return not _outside(counts, scheme).any() and known.any() and int(known.argmax()) == scheme.free


def detect_schemes(semantics: np.ndarray) -> list[LabelScheme]:
    """The known schemes a frame's ids fit (:func:`fits`): free space is most of every driving frame, so
    the most common id tells Occ3D's 17 from OpenOcc's 16 or SurroundOcc's 0."""
    counts = _counts(semantics)
    return [s for s in LABEL_SCHEMES.values() if fits(semantics, s, counts)]


def _named(schemes: list[LabelScheme]) -> str:
    return " or ".join(s.describe() for s in schemes)


def check_labels(semantics: np.ndarray, scheme: LabelScheme, where: str) -> None:
    """Raise a :class:`LabelError` unless `semantics` can be `scheme`'s labels: every id a class of it,
    and, where its free id is absent, no other known scheme that explains the frame (OpenOcc's free 16
    read as Occ3D-nuScenes is vegetation everywhere, and must not pass)."""
    if not semantics.size:
        return
    if int(semantics.min()) >= 0 and int(semantics.max()) < scheme.num_classes and (semantics == scheme.free).any():
        return  # every id a class, free present: the common case, without counting every id
    counts = _counts(semantics)
    beyond = (bool(semantics.size) and int(semantics.min()) < 0) or _outside(counts, scheme).any()
    absent_free = semantics.size > 0 and (len(counts) <= scheme.free or counts[scheme.free] == 0)
    if not beyond and not absent_free:
        return
    others = [s for s in detect_schemes(semantics) if s.class_names != scheme.class_names]
    if not beyond and not others:
        return  # no free voxel, but nothing else fits better: a small crop, say
    low, high = int(semantics.min()), int(semantics.max())
    found = f"holds class ids {low}..{high}"
    if others:
        found += f" and no {scheme.free} (free)" if absent_free else ""
        raise LabelError(
            f"{where} {found}: it looks like {_named(others)} labels, not {scheme.describe()} ones. "
            f"Convert it: occworlds data convert SOURCE OUT --from {others[0].name} (add --labels {scheme.name} "
            "to map its classes onto this scheme's)."
        )
    raise LabelError(
        f"{where} {found}, outside [0, {scheme.num_classes - 1}] for {scheme.describe()} labels, and fits "
        f"no known scheme ({', '.join(LABEL_SCHEMES)}). Remap the labels to the index's classes."
    )


# ---- mapping between schemes --------------------------------------------------------------------------


def label_mapping(source: LabelScheme, target: LabelScheme) -> np.ndarray:
    """``(source.num_classes,)`` int64: the target id of each source id, or :data:`IGNORED`.

    Through the shared vocabulary: the target class of the same Occ3D-nuScenes word, or the one that
    ``covers`` it (its ``representatives`` pick among several, else its own class of that name, else the
    first); a word the target lacks goes to its *others* class, or is ignored where it has none.
    """
    by_word: dict[str, list[int]] = {}
    for i, word in enumerate(target.vocabulary):
        for w in (word, *target.covers.get(target.class_names[i], ())):
            by_word.setdefault(w, []).append(i)
    others = by_word.get("others", [IGNORED])[0]
    table = np.full(source.num_classes, IGNORED, np.int64)
    for i, word in enumerate(source.vocabulary):
        candidates = by_word.get(word)
        if not candidates:
            table[i] = others
            continue
        preferred = target.representatives.get(word, word)
        named = [c for c in candidates if target.class_names[c] == preferred]
        table[i] = (named or candidates)[0]
    return table


def same_labels(source: LabelScheme, target: LabelScheme) -> bool:
    """Whether two schemes give every id the same class (a mapping between them changes nothing)."""
    return source.class_names == target.class_names and source.free == target.free


def describe_mapping(source: LabelScheme, target: LabelScheme) -> list[str]:
    """The lines that say what :func:`label_mapping` merges, renames and drops (empty when the two are one)."""
    if same_labels(source, target):
        return []
    table = label_mapping(source, target)
    lines, merged = [], {}
    for i, j in enumerate(table):
        if j == IGNORED:
            lines.append(f"{source.class_names[i]} -> ignored (no class in {target.title}: free, unobserved)")
        else:
            merged.setdefault(int(j), []).append(source.class_names[i])
    for j, names in merged.items():
        if len(names) > 1 or names[0] != target.class_names[j]:
            lines.append(f"{' + '.join(names)} -> {target.class_names[j]}")
    return lines or [f"the same classes, renumbered ({source.describe()} -> {target.describe()})"]


def remap_frame(
    arrays: dict[str, np.ndarray], source: LabelScheme, target: LabelScheme
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """A frame's arrays with ``semantics`` in `target`'s ids (source ids outside the scheme, such as its
    ignore id, count as ignored), ignored voxels free and outside both masks; and ``(source.num_classes,)``
    voxel counts of each source class that was ignored, for a report."""
    semantics = arrays["semantics"].astype(np.int64)
    table = np.append(label_mapping(source, target), IGNORED)  # one more entry for out-of-scheme ids
    ids = np.where((semantics >= 0) & (semantics < source.num_classes), semantics, source.num_classes)
    mapped = table[ids]
    ignored = mapped == IGNORED
    out = dict(arrays)
    out["semantics"] = np.where(ignored, target.free, mapped).astype(np.uint8)
    for key in ("mask_lidar", "mask_camera"):
        if key in out:
            out[key] = np.where(ignored, 0, out[key]).astype(np.uint8)
    dropped = np.bincount(ids[ignored & (ids < source.num_classes)], minlength=source.num_classes)
    return out, dropped
