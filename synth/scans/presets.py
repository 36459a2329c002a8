"""Simulation settings, the two protocols' category sets and the named presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from synth.scans.room import RoomConfig
from synth.scans.sensor import Intrinsics, NoiseModel

CATEGORY_SYNSETS: dict[str, str] = {
    "chair": "03001627", "table": "04379243", "cabinet": "02933112", "trash bin": "02747177",
    "bookshelf": "02871439", "display": "03211117", "bathtub": "02808440", "sofa": "04256520",
    "bed": "02818832", "file cabinet": "03337140", "bag": "02773838", "lamp": "03636649",
    "printer": "04004475",
}
UNSEEN_TRAIN = ("chair", "table", "cabinet", "trash bin", "bookshelf", "display", "bathtub", "sofa")
UNSEEN_TEST = ("bed", "file cabinet", "bag", "lamp", "printer")
# relative frequency of a category in a room (chairs and tables dominate real rooms)
CATEGORY_WEIGHT: dict[str, float] = {"chair": 3.0, "table": 2.0, "cabinet": 1.5}


def protocol_categories(protocol: str, split: str) -> tuple[str, ...]:
    """Returns the category names a scene of `split` may contain under `protocol`."""
    if protocol == "seen":
        return tuple(CATEGORY_SYNSETS)
    if protocol == "unseen":
        return UNSEEN_TEST if split == "test" else UNSEEN_TRAIN
    raise ValueError(f"`protocol` must be 'seen' or 'unseen', got {protocol!r}")


@dataclass(frozen=True)
class ScanConfig:
    """Everything that shapes a simulated scene (recorded in the manifest)."""

    intrinsics: Intrinsics = Intrinsics()
    noise: NoiseModel = NoiseModel()
    room: RoomConfig = RoomConfig()
    frames: int = 24
    voxel_size: float = 0.03
    trunc_voxels: float = 5.0
    volume_top: float = 2.2  # TSDF volume height (m): furniture fits, ceiling-high walls cut
    objects: tuple[int, int] = (3, 12)
    altered_share: float = 0.3
    pose_sigma: tuple[float, float] = (0.005, 0.2)  # metres, degrees (fusion-side pose error)
    splits: tuple[float, float, float] = (0.8, 0.1, 0.1)  # train, val, test shares of scenes
    min_crop_voxels: int = 20  # objects seen less than this are not annotated (as Scan2CAD)
    min_models: int = 3  # database models needed per category (ground truth is the top 3)
    resolution: int = 32
    padding: int = 2
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Returns a JSON-ready description."""
        return asdict(self)


PRESETS: dict[str, ScanConfig] = {
    # seconds: small rooms, coarse volume, a few low-resolution frames
    "tiny": ScanConfig(
        intrinsics=Intrinsics(width=160, height=120, fx=143.0, fy=143.0, cx=79.5, cy=59.5),
        room=RoomConfig(size_x=(3.0, 3.6), size_y=(3.0, 3.4), clutter=(0, 2), tries=30),
        frames=10, voxel_size=0.05, objects=(3, 5)),
    # the paper's order of size: 2,100 scenes, ~6.3 annotated objects each, 80% train -> ~10.5k
    "default": ScanConfig(),
    # default + furniture in runs and clutter where real rooms keep it (docs/SCANS.md, "Sim-to-real"):
    # neighbours 1-3 cm apart, floor clutter against furniture, items up to pillow / appliance size
    # and in proportion to surface area
    "cluttered": ScanConfig(room=RoomConfig(
        clearance=0.01, p_side_by_side=0.4, side_gap=(0.0, 0.02), clutter=(4, 10),
        p_clutter_by_object=0.8, items=(3, 8), items_per_m2=2.0, item_max=(0.6, 0.45, 0.6))),
    # default + materials the sensor cannot read: a fifth of the 15 cm cells of space leave holes
    "holes": ScanConfig(noise=NoiseModel(patch_dropout=0.2, patch_size=0.15)),
    # default fused in 4 cm voxels: each voxel averages more of the 24 frames' noisy depths, as
    # real scans average thousands (docs/EXPERIMENTS.md, "steering the simulator by its domain gap")
    "coarse": ScanConfig(voxel_size=0.04),
}
DEFAULT_SCENES = {"tiny": 4, "default": 2100, "cluttered": 2100, "holes": 2100, "coarse": 2100}
