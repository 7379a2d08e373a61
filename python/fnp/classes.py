"""Class vocabularies, their orders, anchor sizes and the paper's base / novel splits.

One home for every list of class names fnp uses, so that models, data readers and the
metrics agree without importing each other (the detector needs the class list, not the
metrics). Pure constants, no numpy.

* nuScenes detection classes in the devkit's order (`NUSC_CLASSES`, the order of
  ``DetectionConfig.class_names`` in ``detection_cvpr_2019``) and in mmdetection3d's label
  order (`NUSC_MMDET3D_CLASSES`, the ids of ``metainfo.categories`` in v1.x info files);
* the nuScenes category -> detection class map and the attributes allowed per class;
* KITTI label types (`KITTI_TYPES`) and the classes OpenPCDet's KITTI evaluation can score
  (`KITTI_EVAL_CLASSES`);
* OpenPCDet anchor sizes ``(l, w, h)`` in metres (`NUSCENES_ANCHORS`, `KITTI_ANCHORS`);
* `SPLITS`: the paper's nuScenes settings, name -> (base classes, novel classes).
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "KITTI_ANCHORS",
    "KITTI_ANCHORS_AUTHORS",
    "KITTI_EVAL_CLASSES",
    "KITTI_SPREADS",
    "KITTI_TYPES",
    "NUSCENES_ANCHORS",
    "NUSCENES_SPREADS",
    "NUSC_ATTRIBUTES",
    "NUSC_CATEGORY_TO_CLASS",
    "NUSC_CLASSES",
    "NUSC_CLASS_ATTRIBUTES",
    "NUSC_MMDET3D_CLASSES",
    "SPLITS",
    "split_classes",
]

#: The 10 nuScenes detection classes in the devkit's order (mAP averages over them).
NUSC_CLASSES: tuple[str, ...] = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)

#: The same classes in mmdetection3d's label order (``bbox_label_3d`` ids of v1.x infos).
NUSC_MMDET3D_CLASSES: tuple[str, ...] = (
    "car", "truck", "trailer", "bus", "construction_vehicle",
    "bicycle", "motorcycle", "pedestrian", "traffic_cone", "barrier",
)

#: nuScenes category name -> detection class (devkit ``category_to_detection_name``);
#: categories not listed are not detection classes.
NUSC_CATEGORY_TO_CLASS: dict[str, str] = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}

#: The 8 nuScenes attribute names (the ``attribute`` table of v1.0).
NUSC_ATTRIBUTES: tuple[str, ...] = (
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.moving",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)

_VEHICLE = ("vehicle.moving", "vehicle.parked", "vehicle.stopped")
_CYCLE = ("cycle.with_rider", "cycle.without_rider")

#: Attributes a box of each class may carry (devkit ``detection_name_to_rel_attributes``);
#: barriers and cones have none (their results use ``attribute_name = ""``).
NUSC_CLASS_ATTRIBUTES: dict[str, tuple[str, ...]] = {
    "car": _VEHICLE,
    "truck": _VEHICLE,
    "bus": _VEHICLE,
    "trailer": _VEHICLE,
    "construction_vehicle": _VEHICLE,
    "pedestrian": ("pedestrian.moving", "pedestrian.sitting_lying_down", "pedestrian.standing"),
    "motorcycle": _CYCLE,
    "bicycle": _CYCLE,
    "traffic_cone": (),
    "barrier": (),
}

#: KITTI ``label_2`` object types.
KITTI_TYPES: tuple[str, ...] = (
    "Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare",
)

#: Classes OpenPCDet's KITTI evaluation has IoU thresholds for.
KITTI_EVAL_CLASSES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist", "Van", "Person_sitting", "Truck")

#: OpenPCDet's nuScenes multi-head anchor sizes (l, w, h) in metres, in the
#: authors' class order (cbgs_pp_multihead.yaml; docs/reference.md 1.3).
NUSCENES_ANCHORS: dict[str, tuple[float, float, float]] = {
    "car": (4.63, 1.97, 1.74),
    "truck": (6.93, 2.51, 2.84),
    "construction_vehicle": (6.37, 2.85, 3.19),
    "bus": (10.5, 2.94, 3.47),
    "trailer": (12.29, 2.90, 3.87),
    "barrier": (0.50, 2.53, 0.98),
    "motorcycle": (2.11, 0.77, 1.47),
    "bicycle": (1.70, 0.60, 1.28),
    "pedestrian": (0.73, 0.67, 1.77),
    "traffic_cone": (0.41, 0.41, 1.07),
}

#: The authors' KITTI anchors (l, w, h) (their KITTI port, docs/reference.md 1.3, 1.7): OpenPCDet's
#: pointpillar.yaml for Car, Pedestrian, Cyclist, and nuScenes sizes for the rest (Van and Truck the
#: nuScenes truck, Tram the construction vehicle, Person_sitting the pedestrian). The `reference`
#: preset's table.
KITTI_ANCHORS_AUTHORS: dict[str, tuple[float, float, float]] = {
    "Car": (3.9, 1.6, 1.56),
    "Pedestrian": (0.8, 0.6, 1.73),
    "Cyclist": (1.76, 0.6, 1.73),
    "Van": (6.93, 2.51, 2.84),
    "Truck": (6.93, 2.51, 2.84),
    "Tram": (6.37, 2.85, 3.19),
    "Person_sitting": (0.8, 0.6, 1.73),
}

#: KITTI anchors (l, w, h) of the `fixed` preset (the default): Car, Pedestrian, Cyclist as the
#: authors' (OpenPCDet's pointpillar.yaml); Van, Truck, Tram and Person_sitting the mean sizes of
#: those classes over the KITTI training labels as Frustum PointNets (Qi et al., CVPR 2018) publish
#: them (``g_type_mean_size`` in its ``models/model_util.py``), rounded to cm. The authors' nuScenes
#: stand-ins are 2.5x too short for a tram (16.2 m) and 1.3 m too long for a van, and no box of that
#: size can be tight.
KITTI_ANCHORS: dict[str, tuple[float, float, float]] = {
    **KITTI_ANCHORS_AUTHORS,
    "Van": (5.07, 1.90, 2.21),
    "Truck": (10.14, 2.59, 3.25),
    "Tram": (16.17, 2.53, 3.53),
    "Person_sitting": (0.80, 0.60, 1.27),
}

#: The spread of each class's size around its anchor: one standard deviation of (l, w, h) in
#: metres, the prior of the seeker's fitting stage (`SeekerConfig.spreads`, rust/seek/fit.rs:
#: plausible sides are the anchor within two spreads). Measured per instance on the nuScenes
#: scene of the shared data (scene-0523, v1.0-trainval: car 44 instances, barrier 33, trailer 25,
#: truck 18, pedestrian 13, traffic_cone 11); classes with fewer instances there take 10 % of
#: their anchor (construction_vehicle and bus 25 % of the length: their lengths vary most).
NUSCENES_SPREADS: dict[str, tuple[float, float, float]] = {
    "car": (0.41, 0.17, 0.22),
    "truck": (2.04, 0.45, 0.89),
    "construction_vehicle": (1.59, 0.29, 0.32),
    "bus": (2.63, 0.29, 0.35),
    "trailer": (2.90, 0.27, 0.29),
    "barrier": (0.16, 0.96, 0.06),
    "motorcycle": (0.21, 0.08, 0.15),
    "bicycle": (0.17, 0.06, 0.13),
    "pedestrian": (0.25, 0.13, 0.17),
    "traffic_cone": (0.08, 0.11, 0.11),
}

#: KITTI's: measured over the labelled objects of the shared KITTI frames (six sources: Car 319,
#: Pedestrian 32, Cyclist 38); Van, Truck and Tram take 10 % of their `KITTI_ANCHORS` size,
#: Person_sitting the pedestrians'.
KITTI_SPREADS: dict[str, tuple[float, float, float]] = {
    "Car": (0.37, 0.11, 0.17),
    "Pedestrian": (0.19, 0.19, 0.12),
    "Cyclist": (0.13, 0.10, 0.05),
    "Van": (0.51, 0.19, 0.22),
    "Truck": (1.01, 0.26, 0.33),
    "Tram": (1.62, 0.25, 0.35),
    "Person_sitting": (0.19, 0.19, 0.12),
}

#: The paper's nuScenes splits: name -> (base classes, novel classes).
SPLITS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "setting1": (
        ("car", "construction_vehicle", "trailer", "barrier", "bicycle", "pedestrian"),
        ("truck", "bus", "motorcycle", "traffic_cone"),
    ),
    "setting2": (
        ("car", "bicycle", "pedestrian"),
        ("truck", "bus", "trailer", "construction_vehicle", "motorcycle", "traffic_cone",
         "barrier"),
    ),
    "setting3": ((), NUSC_CLASSES),
}


def split_classes(
    split: str | tuple[Iterable[str], Iterable[str]],
) -> tuple[str, tuple[str, ...], tuple[str, ...]]:
    """(name, base classes, novel classes) of a `SPLITS` key or a (base, novel) pair."""
    if isinstance(split, str):
        if split not in SPLITS:
            raise ValueError(f"split: expected one of {sorted(SPLITS)}, got {split!r}")
        base, novel = SPLITS[split]
        return split, base, novel
    return "custom", tuple(split[0]), tuple(split[1])
