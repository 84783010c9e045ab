"""Label schemes: detection from a frame, refusal of a frame read under the wrong scheme, mappings."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path

from occworlds.data import OccupancyFileError, read_frame
from occworlds.data.labels import (
    IGNORED,
    LABEL_SCHEMES,
    LabelError,
    check_labels,
    describe_mapping,
    detect_schemes,
    get_scheme,
    label_mapping,
    remap_frame,
    scheme_of_grid,
)

OCC3D, OPENOCC, WAYMO = (get_scheme(n) for n in ("occ3d-nuscenes", "openocc", "occ3d-waymo"))


def _semantics(name: str) -> np.ndarray:
    paths = {
        "occ3d": ("occ3d_nuscenes_sample", "29796060110c4163b07f06eff4af0753", "labels.npz"),
        "occ3d-slope": ("occupancy_vis_samples", "occ3d_frame.npz"),
        "openocc": ("occupancy_vis_samples", "openocc_flow_frame.npz"),
    }
    return np.load(shared_path("data", *paths[name]))["semantics"]


@pytest.mark.parametrize("name", sorted(LABEL_SCHEMES))
def test_every_scheme_has_a_free_class_a_road_and_ground_and_maps_onto_occ3d(name):
    scheme = LABEL_SCHEMES[name]
    assert scheme.class_names[scheme.free] == "free" and scheme.vocabulary[scheme.free] == "free"
    assert scheme.road_id in scheme.ground_ids
    table = label_mapping(scheme, OCC3D)
    assert table[scheme.free] == OCC3D.free and table[scheme.road_id] == OCC3D.road_id
    assert (table != IGNORED).all()  # every class has a home in Occ3D-nuScenes' vocabulary
    assert scheme_of_grid(scheme.grid_entry()) is scheme


@pytest.mark.shared
def test_the_real_frames_are_detected_as_their_schemes():
    assert [s.name for s in detect_schemes(_semantics("occ3d"))] == ["occ3d-nuscenes"]
    assert [s.name for s in detect_schemes(_semantics("occ3d-slope"))] == ["occ3d-nuscenes"]
    assert [s.name for s in detect_schemes(_semantics("openocc"))] == ["openocc"]


@pytest.mark.shared
def test_openocc_read_as_occ3d_fails_naming_both_schemes_and_the_fix(tmp_path):
    semantics = _semantics("openocc")  # int32, 16 = free: ids that all fit in Occ3D's range
    with pytest.raises(
        LabelError, match=r"OpenOcc \(16 = free\) labels, not Occ3D-nuScenes \(17 = free\).*--from openocc"
    ):
        check_labels(semantics, OCC3D, "the frame")
    path = tmp_path / "labels.npz"
    ones = np.ones(semantics.shape, np.uint8)
    np.savez(path, semantics=semantics, mask_lidar=ones, mask_camera=ones)  # masks added: it still fails
    with pytest.raises(OccupancyFileError, match="looks like OpenOcc"):
        read_frame(path)
    with pytest.raises(LabelError, match=r"looks like Occ3D-nuScenes \(17 = free\) labels, not OpenOcc"):
        check_labels(_semantics("occ3d"), OPENOCC, "the frame")
    check_labels(semantics, OPENOCC, "the frame")  # its own scheme: fine


def test_a_frame_without_free_that_no_other_scheme_explains_passes():
    road = np.full((8, 8, 1), 11, np.uint8)  # a one-layer crop of the road: no free voxel, and no other scheme's
    check_labels(road, OCC3D, "crop")
    with pytest.raises(LabelError, match=r"class ids 0\.\.18, outside \[0, 17\] .* fits no known scheme"):
        check_labels(np.arange(19, dtype=np.uint8).reshape(19, 1, 1), OCC3D, "odd")


def test_mappings_go_through_the_shared_vocabulary():
    to_occ3d = label_mapping(OPENOCC, OCC3D)
    names = [OCC3D.class_names[i] for i in to_occ3d]
    assert names == list(OPENOCC.class_names)  # the same classes, renumbered: a bijection
    back = label_mapping(OCC3D, OPENOCC)
    assert back[0] == IGNORED and (back[1:] != IGNORED).all()  # OpenOcc has no "others"
    assert describe_mapping(OCC3D, OPENOCC) == ["others -> ignored (no class in OpenOcc: free, unobserved)"]
    waymo = label_mapping(WAYMO, OCC3D)
    for name in ("sign", "traffic_light", "pole", "building"):
        assert OCC3D.class_names[waymo[WAYMO.class_names.index(name)]] == "manmade"
    into_waymo = label_mapping(OCC3D, WAYMO)
    assert WAYMO.class_names[into_waymo[OCC3D.class_names.index("manmade")]] == "building"  # its representative
    assert WAYMO.class_names[into_waymo[OCC3D.class_names.index("truck")]] == "vehicle"  # a covered word
    assert describe_mapping(OCC3D, OCC3D) == []


def test_remapping_ignores_what_has_no_class_as_free_and_unobserved():
    semantics = np.array([[[0, 4, 17, 255]]], np.uint8)  # others, car, free, and an id outside the scheme
    masks = np.ones_like(semantics)
    out, dropped = remap_frame({"semantics": semantics, "mask_camera": masks}, OCC3D, OPENOCC)
    assert out["semantics"].tolist() == [[[16, 0, 16, 16]]]
    assert out["mask_camera"].tolist() == [[[0, 1, 1, 0]]]
    assert dropped[0] == 1 and dropped.sum() == 1  # the one "others" voxel, counted for the report


@pytest.mark.shared
def test_openocc_to_occ3d_and_back_is_the_identity_on_a_real_frame():
    semantics = _semantics("openocc")
    there, _ = remap_frame({"semantics": semantics}, OPENOCC, OCC3D)
    back, dropped = remap_frame(there, OCC3D, OPENOCC)
    assert np.array_equal(back["semantics"], semantics) and not dropped.any()
    road = OCC3D.road_id
    assert (there["semantics"] == road).sum() == (semantics == OPENOCC.road_id).sum()


def test_an_index_names_its_scheme_and_a_wrong_count_is_refused():
    assert scheme_of_grid({"num_classes": 18, "free_class": 17}) is OCC3D  # an index written before schemes
    custom = scheme_of_grid({"num_classes": 3, "free_class": 2, "class_names": ["road", "car", "free"]})
    assert custom.name == "custom" and custom.road == "road"
    with pytest.raises(LabelError, match="names the OpenOcc .* but 18 classes"):
        scheme_of_grid({"labels": "openocc", "num_classes": 18, "free_class": 17})
    with pytest.raises(LabelError, match="Unknown label scheme 'occ4d'"):
        get_scheme("occ4d")
