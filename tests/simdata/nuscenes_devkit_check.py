"""Run by the interpreter of a virtual environment holding nuscenes-devkit (its numpy pin clashes with ours):
`python nuscenes_devkit_check.py VERSION DATAROOT` opens an export with the devkit, walks its token chains with
the devkit's own API and prints what it found as JSON (tests/simdata/test_nuscenes.py compares it)."""

import json
import sys

import numpy as np
from nuscenes.nuscenes import NuScenes


def main(version: str, dataroot: str) -> dict:
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    problems = []
    for scene in nusc.scene:
        tok, stamps, count = scene["first_sample_token"], [], 0
        while tok:
            sample = nusc.get("sample", tok)
            stamps.append(sample["timestamp"])
            count += 1
            last, tok = tok, sample["next"]
            if tok and nusc.get("sample", tok)["prev"] != last:
                problems.append(f"sample {tok}: prev does not point back")
        if count != scene["nbr_samples"] or last != scene["last_sample_token"]:
            problems.append(f"scene {scene['name']}: {count} samples in its chain, nbr_samples {scene['nbr_samples']}")
        if set(np.diff(stamps).tolist()) - {500_000}:
            problems.append(f"scene {scene['name']}: keyframes not 500,000 us apart")
    for sd in nusc.sample_data:
        if sd["next"] and nusc.get("sample_data", sd["next"])["prev"] != sd["token"]:
            problems.append(f"sample_data {sd['token']}: next's prev differs")
        if sd["next"] and nusc.get("sample_data", sd["next"])["channel"] != sd["channel"]:
            problems.append(f"sample_data {sd['token']}: next is another channel")
    for inst in nusc.instance:
        tok, count = inst["first_annotation_token"], 0
        while tok:
            ann = nusc.get("sample_annotation", tok)
            if ann["instance_token"] != inst["token"]:
                problems.append(f"annotation {tok}: another instance in the chain")
            count += 1
            last, tok = tok, ann["next"]
        if count != inst["nbr_annotations"] or last != inst["last_annotation_token"]:
            problems.append(f"instance {inst['token']}: {count} annotations in its chain")
    moving = [a for a in nusc.sample_annotation if a["prev"] and a["next"]]
    speeds = [float(np.linalg.norm(nusc.box_velocity(a["token"])[:2])) for a in moving]
    on_road = []
    for sample in nusc.sample:
        lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        pose = nusc.get("ego_pose", lidar["ego_pose_token"])
        log = nusc.get("log", nusc.get("scene", sample["scene_token"])["log_token"])
        mask = nusc.get("map", log["map_token"])["mask"]
        on_road.append(bool(mask.is_on_mask(pose["translation"][0], pose["translation"][1])))
    lidar_calib = {tuple(c["translation"]) + tuple(c["rotation"]) for c in nusc.calibrated_sensor
                   if nusc.get("sensor", c["sensor_token"])["channel"] == "LIDAR_TOP"}  # fmt: skip
    cam = nusc.get("sample_data", nusc.sample[0]["data"]["CAM_FRONT"])
    _, boxes, K = nusc.get_sample_data(cam["token"])
    return {
        "counts": {t: len(getattr(nusc, t)) for t in nusc.table_names},
        "problems": problems[:20],
        "channels": sorted({sd["channel"] for sd in nusc.sample_data}),
        "median_speed": float(np.median(speeds)) if speeds else None,
        "ego_on_road": float(np.mean(on_road)),
        "lidar_calibrations": [list(c) for c in lidar_calib],
        "cam_front_intrinsic": np.asarray(K).tolist(),
        "cam_front_image": nusc.get_sample_data_path(cam["token"]),
        "cam_front_boxes": {b.token: b.center.tolist() for b in boxes},  # in the camera frame
        "categories": sorted({a["category_name"] for a in nusc.sample_annotation}),
        "scene_names": [s["name"] for s in nusc.scene],
    }


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], sys.argv[2])))
