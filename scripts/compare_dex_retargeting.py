"""Runs dex-retargeting 0.5.0 (position mode, its Allegro config) on the keypoints that
`cargo run --release -p flowhoi-retarget --example retarget_mano` writes, and prints its
speed and error as JSON, for the ratios in crates/retarget/README.md.

    pip install dex-retargeting==0.5.0 torch six pin
    cargo run --release -p flowhoi-retarget --example retarget_mano
    python3 scripts/compare_dex_retargeting.py [target/retarget/keypoints_scaled.npy]

The keypoints are MANO OpenPose-order joints in the world frame, already scaled by 1.6 about
the wrist (dex-retargeting's position mode has no scale). Its config solves a free 6-DOF root
plus the 16 joints per frame, warm-started from the previous frame, like our streaming mode.
"""
import json
import pathlib
import sys
import tempfile
import time

import numpy as np
from dex_retargeting.constants import HandType, RetargetingType, RobotName, get_default_config_path
from dex_retargeting.retargeting_config import RetargetingConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent


def main():
    path = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "target/retarget/keypoints_scaled.npy"
    kp = np.load(path)
    with tempfile.TemporaryDirectory() as tmp:
        # dex-retargeting looks for <urdf_dir>/allegro_hand/allegro_hand_right.urdf.
        (pathlib.Path(tmp) / "allegro_hand").symlink_to(ROOT / "crates/retarget/assets/allegro")
        RetargetingConfig.set_default_urdf_dir(tmp)
        cfg_path = get_default_config_path(RobotName.allegro, RetargetingType.position, HandType.right)
        retargeting = RetargetingConfig.load_from_file(cfg_path).build()
        indices = retargeting.optimizer.target_link_human_indices
        robot = retargeting.optimizer.robot
        links = retargeting.optimizer.body_names
        link_ids = [robot.get_link_index(n) for n in links]
        # Warm-up frame (not timed), then every frame.
        retargeting.retarget(kp[0][indices])
        retargeting.reset()
        errors = []
        t0 = time.perf_counter()
        qs = []
        for frame in kp:
            qs.append(retargeting.retarget(frame[indices]))
        elapsed = time.perf_counter() - t0
        for frame, q in zip(kp, qs):
            robot.compute_forward_kinematics(q)
            pos = np.array([robot.get_link_pose(i)[:3, 3] for i in link_ids])
            errors.append(np.linalg.norm(pos - frame[indices], axis=1))
    errors = np.array(errors)
    print(json.dumps({
        "dex_retargeting": "0.5.0 position mode",
        "frames": len(kp),
        "ms_per_frame": elapsed * 1e3 / len(kp),
        "mean_target_link_error_mm": float(errors.mean() * 1e3),
        "per_link_error_mm": dict(zip(links, (errors.mean(axis=0) * 1e3).tolist())),
    }, indent=2))


if __name__ == "__main__":
    main()
