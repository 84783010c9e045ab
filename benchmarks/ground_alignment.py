"""How a crop should find the ground: three ways of fitting real frames to a model's ground layer, scored.

    python benchmarks/ground_alignment.py                        # the shared real frames, the bundled model
    python benchmarks/ground_alignment.py --model MODEL --frame A.npz --frame B.npz

Each real frame (Occ3D-nuScenes or OpenOcc, its labels mapped onto the model's) is fitted to the model's
grid three ways, then reconstructed by the model's tokenizer:

- ``column``: each column shifted by the ground under it (``data crop --like``, the default);
- ``scene``: one shift, the road's lowest layer under at least 5 % of its columns (``--align scene``);
- ``majority``: one shift, the layer holding most road voxels (what ``data crop`` did before).

Prints one Markdown row per frame and way: the occupied voxels left below the window, the share of the
road's columns whose surface (lowest road voxel) lands on the model's ground layer, and the
reconstruction's IoU, mIoU over the present classes and road IoU. Needs the frames in ../shared/data
(licensed apart; not in the repository).
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import torch

from occworlds import from_pretrained
from occworlds.data import SceneIndex, SceneRecord, write_frame
from occworlds.data.crop import crop_dataset
from occworlds.data.fit import crop_like
from occworlds.data.formats import read_source_frame
from occworlds.data.formats.base import placeholder_poses
from occworlds.data.ground import road_surface
from occworlds.data.labels import LabelScheme, remap_frame, scheme_of_spec
from occworlds.metrics import OccupancyIoU

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
FRAMES = (
    SHARED / "occ3d_nuscenes_sample" / "29796060110c4163b07f06eff4af0753" / "labels.npz",
    SHARED / "occupancy_vis_samples" / "occ3d_frame.npz",
    SHARED / "occupancy_vis_samples" / "openocc_flow_frame.npz",
)


def one_frame_index(path: Path, root: Path, target: LabelScheme) -> SceneIndex:
    """A dataset of the one frame at `path`, its labels mapped onto `target`."""
    arrays, fmt, scheme = read_source_frame(path)
    arrays, _ = remap_frame(arrays, scheme, target)
    write_frame(
        root / "gts" / "s" / "t" / "labels.npz", arrays["semantics"], arrays["mask_lidar"], arrays["mask_camera"]
    )
    grid = {"size": list(fmt.grid_size), "voxel_size": fmt.voxel_size, "range": list(fmt.point_cloud_range)}
    frames = [{"token": "t", "path": "gts/s/t/labels.npz", "timestamp": 0}]
    index = SceneIndex(root, [SceneRecord("s", frames, placeholder_poses(1))], grid={**grid, **target.grid_entry()})
    index.save()
    return index


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="cascadeocc-tiny.synthetic", help="a zoo name or a saved folder")
    parser.add_argument("--frame", action="append", type=Path, help="a frame file (default: the shared ones)")
    args = parser.parse_args()
    model = from_pretrained(args.model)
    tokenizer = getattr(model, "tokenizer", model).eval()
    spec = model.occupancy
    labels = scheme_of_spec(spec)
    road = labels.road_id
    print(
        "| frame | ground found by | left below | road surface on the ground layer | IoU | mIoU (present) | road IoU |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for path in args.frame or [f for f in FRAMES if f.is_file()]:
        with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the tops left out are reported in the table's terms instead
            source = one_frame_index(path, Path(tmp) / "source", labels)
            semantics = source.read_frame(source.scenes[0], 0)["semantics"]
            x0, y0 = ((n - m) // 2 for n, m in zip(semantics.shape[:2], spec.grid_size[:2]))
            counts = (semantics[x0 : x0 + spec.grid_size[0], y0 : y0 + spec.grid_size[1]] == road).sum((0, 1))
            majority = int(counts.argmax()) - spec.ground_layer
            fitted = {
                "column": crop_like(source, Path(tmp) / "column", spec, progress=False),
                "scene": crop_like(source, Path(tmp) / "scene", spec, align="scene", progress=False),
                "majority": crop_dataset(
                    source, Path(tmp) / "majority", spec.grid_size, z_offset=majority, progress=False
                ),
            }
            for way, index in fitted.items():
                occ = torch.from_numpy(index.read_frame(index.scenes[0], 0)["semantics"])[None, None].long()
                with torch.no_grad():
                    predicted = tokenizer.decode(tokenizer.encode(occ)).argmax(-1)
                metric = OccupancyIoU(1, spec.num_classes, spec.free_class)
                metric.update(predicted, occ)
                scores = metric.compute()
                surface = road_surface(occ[0, 0].numpy(), road)
                on_ground = (surface == spec.ground_layer).sum() / max(int((surface >= 0).sum()), 1)
                below = index.provenance["crop"]["below"]
                print(
                    f"| {path.name} | {way} | {100 * below:.1f} % | {100 * float(on_ground):.0f} % | "
                    f"{scores.iou[0]:.1f} | {scores.miou_present[0]:.1f} | {scores.per_class[0][road]:.1f} |"
                )


if __name__ == "__main__":
    main()
